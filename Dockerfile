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
    RIDEPOOL_CACHE_DIR=/cache \
    NUMBA_CACHE_DIR=/cache/numba
# NUMBA_CACHE_DIR: the compiled schedule kernels are kept in the cache volume, so only the first
# container on a machine compiles them

WORKDIR /app

# layers from the least to the most often changed: the dependencies (read from pyproject.toml,
# so a code edit does not reinstall them), the scenario data, then the code itself
COPY pyproject.toml README.md ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt \
    && mkdir -p /cache /runs
# (root in the container: ./runs is a bind mount that a fixed uid may not be able to write)

# the scenario data: installed packages find it through RIDEPOOL_DATA_DIR
COPY data ./data

COPY services ./services
COPY dispatcher ./dispatcher
COPY repositioner ./repositioner
COPY simulator_client ./simulator_client
RUN pip install --no-deps .

VOLUME ["/cache", "/runs"]
EXPOSE 8000
ENTRYPOINT ["ridepool"]
CMD ["--help"]
