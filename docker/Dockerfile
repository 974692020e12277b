# One image for the Dask scheduler, the workers and the driver (`lvuq run`).
# Build from the repository root:  docker build -f docker/Dockerfile -t lvuq .
#
# Build arguments (both optional):
#   BASE_IMAGE  an image with Python 3.11 and its venv module (default python:3.11-slim); e.g. one
#               made from Debian packages where no image registry is reachable (README, Larger machines)
#   WHEELHOUSE  a folder of wheels inside the build context, filled by
#               `python -m pip download --only-binary=:all: --dest FOLDER . "setuptools>=68" wheel`:
#               lvuq and its dependencies are installed from it alone (no package index); default
#               empty: from the package index
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}
ARG WHEELHOUSE=

ENV PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    PIP_NO_CACHE_DIR=1 \
    PATH=/opt/venv/bin:$PATH

# A virtual environment of its own: the same on any base image (Debian's python3 refuses
# system-wide pip installs), its `python`, `dask` and `lvuq` first on PATH.
RUN python3 -m venv /opt/venv

WORKDIR /opt/lvuq
# (pyproject.toml comes along so that the COPY has a source when WHEELHOUSE is empty)
COPY pyproject.toml ${WHEELHOUSE} /tmp/wheelhouse/
RUN if [ -n "$WHEELHOUSE" ]; then \
        printf '[global]\nno-index = true\nfind-links = /tmp/wheelhouse\n' > /opt/venv/pip.conf; fi
# The dependencies in a layer of their own, rebuilt only when pyproject.toml changes.
COPY pyproject.toml ./
RUN python -c "import tomllib; print(*tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies'], sep='\n')" \
        > /tmp/requirements.txt && python -m pip install -r /tmp/requirements.txt
# Then what changes more often, each after the steps that do not need it (a changed study rebuilds
# no install step, a changed mesh no install).
COPY README.md ./
COPY lvuq ./lvuq
# The same install step as the README's main command.
RUN python -m pip install -e .
# lvuq's modules and its element kernels compiled into the image (.pyc files, numba's cache beside
# the kernels), so that no container compiles them again: one solve of the coarse LV (lvuq's own
# caches off, so that the image holds no kept solution or ordering of this build).
COPY meshes ./meshes
RUN python -m compileall -q lvuq && LVUQ_CACHE_DIR=off python -c "from lvuq.lv.model import LVForwardMap, \
        model_a_means; LVForwardMap('meshes/lv-coarse.msh').solve(model_a_means())"
COPY workflows ./workflows
# (pip.conf goes: pip in a container built from a wheelhouse reaches the package index again)
RUN rm -rf /tmp/wheelhouse /tmp/requirements.txt /opt/venv/pip.conf

# The store lives on a volume shared by the driver and every worker.
VOLUME ["/data"]
# 8786: the scheduler (run code as this container's user: keep it on a private network or use
# TLS); 8787: its dashboard (task names, logs, paths: publish it on loopback, see compose.yml).
EXPOSE 8786 8787
CMD ["dask", "scheduler"]
