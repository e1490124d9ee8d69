# One image for every piezolab role; docker-compose.yml picks the subcommand.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY piezolab ./piezolab
COPY services ./services
COPY benchmarks ./benchmarks
COPY backend ./backend
RUN pip install --no-cache-dir .
ENTRYPOINT []
