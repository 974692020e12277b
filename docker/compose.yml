# A scheduler, two workers and a driver running the demo study against them.
# The store is on the shared volume /data (every worker writes its own samples).
#   docker compose -f docker/compose.yml up --build
# Then: docker compose -f docker/compose.yml run --rm driver lvuq status --store /data/store.zarr
name: lvuq

services:
  scheduler:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: lvuq:latest
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "8787:8787"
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
