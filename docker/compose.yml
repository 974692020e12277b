# A scheduler, two workers and a driver running the demo study against them.
# The store is on the shared volume /data (every worker writes its own samples).
#   docker compose -f docker/compose.yml up --build
# Then: docker compose -f docker/compose.yml run --rm driver lvuq status --store /data/store.zarr
#
# Security: the scheduler (8786) is reachable only inside this project's Docker network (not
# published), which is why plain tcp:// is used between the containers; whoever can connect to
# it can run code in the containers. The dashboard is published on the host's loopback only:
# http://127.0.0.1:8787/status (from elsewhere: ssh -L 8787:127.0.0.1:8787 HOST). To reach the
# scheduler from outside, give it TLS certificates (dask scheduler --tls-ca-file/--tls-cert/
# --tls-key, the same on the workers) and the driver a [security] cluster file (README, Security).
name: lvuq

services:
  scheduler:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: lvuq:latest
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "127.0.0.1:8787:8787"   # the dashboard on the host's loopback only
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
    command: ["lvuq", "run", "workflows/demo.toml", "--scheduler", "tcp://scheduler:8786",
              "--store", "/data/store.zarr", "--report-dir", "/data/report-demo"]
    volumes:
      - store:/data

volumes:
  store:
