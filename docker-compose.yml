# The services of a replay run: Redis, the dispatcher (REST, :8000) and the repositioner worker,
# plus the replay client as a one-shot service under the "replay" profile. The commands are the
# ones `ridepool up` starts (simulator_client/up/command.py, `service_argv`); the scenario, slice,
# seed and run must be the same in all three, so they come from the same variables:
#
#   export RIDEPOOL_REDIS_PASSWORD=$(openssl rand -hex 24)   # required: Redis's requirepass
#   docker compose up -d                      # redis, dispatcher, repositioner
#   export RIDEPOOL_TOKEN=$(docker compose exec dispatcher ridepool tokens create --role operator)
#   docker compose --profile replay run --rm replay
#   RIDEPOOL_REPOSITIONING=qt RIDEPOOL_RUN=qt-1 docker compose --profile replay up
#
# Redis asks for the password and is not published on the host (only the services reach it);
# the services get it in RIDEPOOL_REDIS_URL, not on their command lines. The dispatcher (:8000)
# wants a token on every call but /healthz (docs/SERVICES.md, Authentication).
#
# Outputs (kpis.json, events.parquet, ...) land in ./runs/<run>. The all-pairs tables and zones
# are built once into the `cache` volume (minutes cold; the health checks allow for it).

x-ridepool: &ridepool
  build: .
  image: ridepool:latest
  volumes:
    - cache:/cache
  restart: unless-stopped
  environment:
    RIDEPOOL_REDIS_URL: redis://:${RIDEPOOL_REDIS_PASSWORD:?set RIDEPOOL_REDIS_PASSWORD}@redis:6379/0

services:
  redis:
    image: redis:7-alpine
    # the password from the environment (sh expands it), so it is not in the compose file
    command:
      - sh
      - -c
      - exec redis-server --requirepass "$$RIDEPOOL_REDIS_PASSWORD" --save "" --appendonly yes --appendfsync everysec
    environment:
      RIDEPOOL_REDIS_PASSWORD: ${RIDEPOOL_REDIS_PASSWORD:?set RIDEPOOL_REDIS_PASSWORD}
      REDISCLI_AUTH: ${RIDEPOOL_REDIS_PASSWORD:?set RIDEPOOL_REDIS_PASSWORD}
    # no `ports:`: Redis is reachable from the services' network only, never from the host
    # an append-only file in the `redis` volume, fsynced every second: a restarted Redis keeps
    # the runs (README "Redis persistence"); a store that lost a run is refused, not refilled
    volumes:
      - redis:/data
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 2s
      timeout: 2s
      retries: 30

  dispatcher:
    <<: *ridepool
    command:
      - dispatcher
      - --scenario
      - ${RIDEPOOL_SCENARIO:-chicago}
      - --seed
      - ${RIDEPOOL_SEED:-0}
      - --start
      - ${RIDEPOOL_START:-7h}
      - --end
      - ${RIDEPOOL_END:-9h}
      - --run
      - ${RIDEPOOL_RUN:-default}
      - --host
      - 0.0.0.0
      - --port
      - "8000"
      - --assignment
      - ${RIDEPOOL_ASSIGNMENT:-v2rb}
    ports:
      - "8000:8000"
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 300s

  repositioner:
    <<: *ridepool
    command:
      - repositioner
      - --scenario
      - ${RIDEPOOL_SCENARIO:-chicago}
      - --seed
      - ${RIDEPOOL_SEED:-0}
      - --start
      - ${RIDEPOOL_START:-7h}
      - --end
      - ${RIDEPOOL_END:-9h}
      - --run
      - ${RIDEPOOL_RUN:-default}
      - --repositioning
      - ${RIDEPOOL_REPOSITIONING:-react}
      - --forecast
      - ${RIDEPOOL_FORECAST:-perfect}
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test:
        - CMD
        - ridepool
        - repositioner
        - --check-health
        - --run
        - ${RIDEPOOL_RUN:-default}
      interval: 5s
      timeout: 5s
      retries: 5
      start_period: 300s

  replay:
    <<: *ridepool
    profiles: ["replay"]
    restart: "no"
    command:
      - replay
      - --dispatcher
      - http://dispatcher:8000
      - --scenario
      - ${RIDEPOOL_SCENARIO:-chicago}
      - --seed
      - ${RIDEPOOL_SEED:-0}
      - --start
      - ${RIDEPOOL_START:-7h}
      - --end
      - ${RIDEPOOL_END:-9h}
      - --fleet
      - ${RIDEPOOL_FLEET:-200}
      - --assignment
      - ${RIDEPOOL_ASSIGNMENT:-v2rb}
      - --repositioning
      - ${RIDEPOOL_REPOSITIONING:-react}
      - --forecast
      - ${RIDEPOOL_FORECAST:-perfect}
      - --out
      - /runs/${RIDEPOOL_RUN:-default}
      - --run
      - ${RIDEPOOL_RUN:-default}
      - --no-progress
    environment:
      # an operator token: `docker compose exec dispatcher ridepool tokens create --role operator`
      RIDEPOOL_TOKEN: ${RIDEPOOL_TOKEN:-}
    volumes:
      - cache:/cache
      - ./runs:/runs
    depends_on:
      dispatcher:
        condition: service_healthy
      repositioner:
        condition: service_healthy

volumes:
  cache:
  redis:
