# The built-in synthetic warehouse: vipr synth --preset quickstart --out data/quickstart (160×120 frames).
root: data/quickstart
# The APR family sees 64² centre crops of frames resized to a 72-pixel short side: small enough
# for a CPU. The flow (RPR, E2E) runs on the whole 160×120 frames.
short_side: 72
crop: 64
flow:
  backend: dis
  options: {preset: medium}
num_workers: 2
