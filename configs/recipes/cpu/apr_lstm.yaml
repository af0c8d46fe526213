# The APR+LSTM baseline (Table 1: an LSTM over the three frames' features) with the CPU APR recipe.
recipe: apr.yaml
model:
  init_args:
    temporal: lstm
data:
  init_args:
    # Every third window, so that each frame passes the encoder about once per epoch, as in
    # the APR and PoseNet: the same compute and the same frames for every method. Batches of
    # 11 windows (33 frames) give it about the APR's number of optimiser steps too, which a
    # one-cycle schedule of a few hundred steps depends on.
    stride: 3
    batch_size: 11
