# ridepool: one image for every service; the entry point is the `ridepool` command line.
#   docker build -t ridepool .
#   docker run --rm ridepool simulate --fleet 200 --start 7h --end 9h --out /runs/a
# docker-compose.yml runs `ridepool dispatcher`, `ridepool repositioner` and `ridepool replay`.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    RIDEPOOL_DATA_DIR=/app/data \
    RIDEPOOL_CACHE_DIR=/cache

WORKDIR /app

# the code first (changes rarely invalidate the data layer below, and vice versa)
COPY pyproject.toml README.md ./
COPY services ./services
COPY dispatcher ./dispatcher
COPY repositioner ./repositioner
COPY simulator_client ./simulator_client
# (root in the container: ./runs is a bind mount that a fixed uid may not be able to write)
RUN pip install . && mkdir -p /cache /runs

# the scenario data: installed packages find it through RIDEPOOL_DATA_DIR
COPY data ./data

VOLUME ["/cache", "/runs"]
EXPOSE 8000
ENTRYPOINT ["ridepool"]
CMD ["--help"]
