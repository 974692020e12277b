# One image for the Dask scheduler, the workers and the driver (`lvuq run`).
# Build from the repository root:  docker build -f docker/Dockerfile -t lvuq .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    PIP_NO_CACHE_DIR=1

WORKDIR /opt/lvuq
COPY pyproject.toml README.md ./
COPY lvuq ./lvuq
COPY meshes ./meshes
COPY workflows ./workflows

# The same install step as the README's main command.
RUN python -m pip install -e .

# The store lives on a volume shared by the driver and every worker.
VOLUME ["/data"]
# 8786: the scheduler (run code as this container's user: keep it on a private network or use
# TLS); 8787: its dashboard (task names, logs, paths: publish it on loopback, see compose.yml).
EXPOSE 8786 8787
CMD ["dask", "scheduler"]
