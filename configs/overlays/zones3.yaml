# Overlay: the RPR input on 3 × 3 flow zones instead of the paper's 16 × 16 (paper §6: the E2E
# variant with 3 × 3 zones helps on 7-Scenes, whose motion between frames is under 2 cm, and hurts
# on the Industry data). Give it to the RPR and to the E2E stage that starts from that RPR, each
# with its own run folder; the E2E run reports as `e2e_zones3` (docs/methods.md).
dataset:
  flow:
    zones: 3
