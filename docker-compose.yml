# ChangeCal services. Default: the service on SQLite in a volume.
#   docker compose up                      # http://127.0.0.1:8000 (tokens required: see README)
#   docker compose --profile postgres up   # two replicas on one PostgreSQL, :8001 and :8002
services:
  changecal:
    build: .
    ports: ["127.0.0.1:8000:8000"]
    volumes: ["changecal-data:/data"]
    environment:
      DATABASE_URL: ${DATABASE_URL:-}
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health')"]
      interval: 5s
      timeout: 3s
      retries: 10

  postgres:
    profiles: ["postgres"]
    image: postgres:15
    environment:
      POSTGRES_USER: changecal
      POSTGRES_PASSWORD: changecal
      POSTGRES_DB: changecal
    volumes: ["changecal-pg:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U changecal -d changecal"]
      interval: 3s
      timeout: 3s
      retries: 20

  # Two replicas of the service on one PostgreSQL database (the multi-cell shape): a
  # controller on each, tuples learned through one are used by the other's next estimate,
  # and the event stream of either shows both. The schema is migrated once, by a one-shot
  # job, before either replica starts; the replicas do not migrate (two concurrent
  # migrations would race).
  migrate-pg:
    profiles: ["postgres"]
    build: .
    command: ["changecal", "migrate"]
    environment:
      DATABASE_URL: postgresql+psycopg://changecal:changecal@postgres:5432/changecal
    depends_on:
      postgres:
        condition: service_healthy

  changecal-pg:
    profiles: ["postgres"]
    build: .
    ports: ["127.0.0.1:8001:8000"]
    environment: &replica-env
      DATABASE_URL: postgresql+psycopg://changecal:changecal@postgres:5432/changecal
      CHANGECAL_MIGRATE_ON_START: "false"
    depends_on: &replica-deps
      postgres:
        condition: service_healthy
      migrate-pg:
        condition: service_completed_successfully
    healthcheck: &replica-health
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health')"]
      interval: 5s
      timeout: 3s
      retries: 10

  changecal-pg-2:
    profiles: ["postgres"]
    build: .
    ports: ["127.0.0.1:8002:8000"]
    environment: *replica-env
    depends_on: *replica-deps
    healthcheck: *replica-health

volumes:
  changecal-data:
  changecal-pg:
