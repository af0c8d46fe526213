# The APR+LSTM baseline (Table 1) on the quickstart data, with the CPU APR recipe.
recipe: recipes/cpu/apr_lstm.yaml
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/apr_lstm
