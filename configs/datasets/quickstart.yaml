# The built-in synthetic warehouse: vipr synth --preset quickstart --out data/quickstart (160×120 frames).
root: data/quickstart
# The APR family sees whole frames resized to 64×48: small enough for a CPU, and the whole view
# carries more of the map than a square centre crop (benchmarks/README.md, "The quickstart APR").
# The flow (RPR, E2E) runs on the whole 160×120 frames.
short_side: 48
crop: null
flow:
  backend: dis
  options: {preset: medium}
num_workers: 2
