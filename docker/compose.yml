# A scheduler, two workers and a driver running the demo study against them (another study of the
# image: LVUQ_STUDY=workflows/demo-quick.toml docker compose -f docker/compose.yml up).
# The store is on the shared volume /data (every worker writes its own samples).
#   docker compose -f docker/compose.yml up --build
# (the same with docker-compose 1.29; the project is named after this folder unless -p NAME).
# Where no image registry is reachable, build on a base image of your own and a wheelhouse in the
# repository (Dockerfile, build arguments):
#   LVUQ_BASE_IMAGE=lvuq-base:bookworm LVUQ_WHEELHOUSE=wheelhouse docker compose -f docker/compose.yml up --build
# Then: docker compose -f docker/compose.yml run --rm driver lvuq status --store /data/store.zarr
#
# Security: the scheduler (8786) is reachable only inside this project's Docker network (not
# published), which is why plain tcp:// is used between the containers; whoever can connect to
# it can run code in the containers. The dashboard is published on the host's loopback only:
# http://127.0.0.1:8787/status (from elsewhere: ssh -L 8787:127.0.0.1:8787 HOST). To reach the
# scheduler from outside, give it TLS certificates (dask scheduler --tls-ca-file/--tls-cert/
# --tls-key, the same on the workers) and the driver a [security] cluster file (README, Security).
services:
  scheduler:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        BASE_IMAGE: ${LVUQ_BASE_IMAGE:-python:3.11-slim}
        WHEELHOUSE: ${LVUQ_WHEELHOUSE:-}
    image: lvuq:latest
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "127.0.0.1:${LVUQ_DASHBOARD_PORT:-8787}:8787"   # the dashboard on the host's loopback only
    volumes:
      - store:/data

  worker:
    image: lvuq:latest
    depends_on:
      - scheduler
    command: ["dask", "worker", "tcp://scheduler:8786", "--nworkers", "1", "--nthreads", "1",
              "--memory-limit", "4GB", "--local-directory", "/tmp/dask"]
    deploy:
      replicas: 2
    volumes:
      - store:/data

  driver:
    image: lvuq:latest
    depends_on:
      - scheduler
      - worker
    # LVUQ_STUDY: another study file of the image (workflows/demo-quick.toml: 32 solves, a quick check)
    command: ["lvuq", "run", "${LVUQ_STUDY:-workflows/demo.toml}", "--scheduler", "tcp://scheduler:8786",
              "--store", "/data/store.zarr", "--out", "/data/report"]
    volumes:
      - store:/data

volumes:
  store:
