# The APR+LSTM baseline (Table 1: an LSTM over the three frames' features) with the paper's APR settings.
recipe: apr.yaml
model:
  init_args:
    temporal: lstm
