# The online PE (the project's, docs/methods.md) for the paper-sized runs: the CPU recipe with
# twice its epochs.
recipe: ../cpu/pe_online.yaml
trainer:
  max_epochs: 4
