"""The tiny pipeline the PE, online-PE and logger tests share: the quickstart configs with the debug overlay."""

from pathlib import Path

import yaml

CONFIGS = Path(__file__).parents[1] / "configs"
DEBUG = CONFIGS / "overlays" / "debug.yaml"
STAGES = ("apr", "rpr", "pe", "pe_online", "pe_votes", "e2e")
FUSION = ("fusion_ekf", "fusion_ekf_causal", "fusion_ekf_rts")
# The stage tag each stage's checkpoint carries (the vote PE is the PE stage with other inputs).
TAGS = {"pe_votes": "pe"}


def write_pipeline(folder: Path, root: Path, out: Path, *, stages=STAGES, extra: dict | None = None,
                   fusion=FUSION) -> Path:
    """A pipeline on ``root`` whose stages run the quickstart configs with the debug overlay."""
    arguments = {stage: [] for stage in stages}
    arguments["pe"] = arguments.get("pe", []) + ["--trainer.max_epochs", "3"]
    for stage, more in (extra or {}).items():
        arguments[stage] += more
    plan = {stage: {"configs": [str(CONFIGS / f"{stage}_quickstart.yaml"), str(DEBUG)],
                    "arguments": arguments[stage]} for stage in stages}
    plan.update({name: True for name in fusion})
    (folder / "stages.yaml").write_text(yaml.safe_dump(plan))
    config = folder / "tiny.yaml"
    # The quickstart dataset section on the tiny data, with a longer held-out tail than the default,
    # so that the fusion's noise estimate has windows.
    dataset = {**yaml.safe_load((CONFIGS / "datasets" / "quickstart.yaml").read_text()), "root": str(root),
               "num_workers": 0, "holdout_fraction": 0.2}
    config.write_text(yaml.safe_dump({"name": "tiny", "out": str(out), "dataset": dataset, "stages": "stages.yaml"}))
    return config
