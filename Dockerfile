# One image for every piezolab role; docker-compose.yml picks the subcommand.

# The browser console, built from the repo's npm lock file.
FROM node:20-slim AS console
WORKDIR /app/frontend
COPY frontend/package.json frontend/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY frontend ./
RUN npm run build

FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY piezolab ./piezolab
COPY services ./services
COPY benchmarks ./benchmarks
COPY backend ./backend
COPY experiments ./experiments
COPY runlog ./runlog
COPY stack ./stack
COPY cli ./cli
COPY --from=console /app/frontend/dist ./frontend/dist
# Editable, so that the backend finds the console at /app/frontend/dist beside its package.
RUN pip install --no-cache-dir -e .
# numba's cache of the services' kernels, in the image (as make setup does): otherwise each
# container compiles them before it reports ready (a stage ~1 min on 2 cores, past the
# launchers' 60 s). A host with another CPU model recompiles (numba keys the cache by it).
RUN python -m piezolab.control.warm
ENTRYPOINT []
