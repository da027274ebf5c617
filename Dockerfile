# syntax=docker/dockerfile:1
#
# One image for both roles; the command picks the role:
#   API:     the default CMD below
#   worker:  rq worker -c worker.rqconfig -w worker.rqworker.Worker
#
# CPU build (default):   docker build -t selfsample .
# CUDA build:            docker build -t selfsample:cuda --build-arg TORCH_VARIANT=cu128 .
# TORCH_VARIANT is the name of a PyTorch wheel index (cpu, cu126, cu128, ...);
# the CUDA wheels bring their own CUDA runtime, so the host needs only the
# NVIDIA driver and the container toolkit.  No secret is baked in: API keys,
# the Redis URL and S3 credentials come from the environment at run time.

ARG PYTHON_VERSION=3.11
FROM python:${PYTHON_VERSION}-slim-bookworm

ARG TORCH_VERSION=2.13.0
ARG TORCH_VARIANT=cpu
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/${TORCH_VARIANT}

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH

RUN python -m venv /opt/venv

# torch first and on its own layer: it is most of the image and changes least.
# Installing it from the variant's index means the project's `torch>=2.1`
# is already satisfied, so pip never swaps in PyPI's default build.
RUN pip install --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"

# The project itself, with boto3 for s3:// storage.  The build context is
# bind-mounted, so no source tree or build directory is left in a layer.
# constraints.txt pins what the tests passed with (its torch==2.13.0 also
# admits the variant's 2.13.0+cpu / +cu128 build installed above).
RUN --mount=type=bind,source=.,target=/src,rw \
    pip install -c /src/constraints.txt "/src[s3]" \
    && python -c "import selfsample, worker.rqworker, service"

RUN useradd --create-home --uid 10001 --user-group selfsample \
    && mkdir -p /data \
    && chown selfsample:selfsample /data

USER selfsample
WORKDIR /home/selfsample

# Job files (the default local storage) on a volume that compose shares
# between the API and the workers; per-job scratch stays in the container.
ENV SELFSAMPLE_STORAGE_URL=/data/jobs \
    SELFSAMPLE_DATA_DIR=/data \
    SELFSAMPLE_WORK_DIR=/tmp/selfsample-work
VOLUME ["/data"]

EXPOSE 8000

# The API's liveness; the worker role overrides it (see docker-compose.yml).
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4)"]

CMD ["uvicorn", "service.app:create_app", "--factory", "--host", "0.0.0.0", "--port", "8000"]
