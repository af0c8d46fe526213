# Overlay: run any stage on the CPU in full precision.
trainer:
  accelerator: cpu
  precision: 32-true
