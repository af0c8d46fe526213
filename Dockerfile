# vipr on a CUDA PyTorch image; the entry point is the `vipr` command.
#   docker build -t vipr .
#   docker run --gpus all --rm -v "$PWD:/work" -w /work vipr fit --config /opt/vipr/configs/rpr_industry3.yaml
# Another PyTorch/CUDA pair: docker build --build-arg BASE=pytorch/pytorch:<tag>-runtime -t vipr .
ARG BASE=pytorch/pytorch:2.8.0-cuda12.9-cudnn9-runtime
FROM ${BASE}

WORKDIR /opt/vipr
COPY pyproject.toml README.md ./
COPY src ./src
COPY callbacks ./callbacks
COPY configs ./configs
# Keep the image's CUDA builds of torch and torchvision: pip must not replace them with others.
RUN python -c "import torch, torchvision; print(f'torch=={torch.__version__}\ntorchvision=={torchvision.__version__}')" \
        > /tmp/constraints.txt \
    && pip install --no-cache-dir -c /tmp/constraints.txt . \
    && rm /tmp/constraints.txt \
    && vipr --help > /dev/null

# wandb logs offline unless told otherwise (vipr.orchestration.loggers); runs go wherever the job's folder is.
WORKDIR /work
ENTRYPOINT ["vipr"]
CMD ["--help"]
