# The Proctor image used by every service of compose.yaml (CPU only).
FROM python:3.11-slim
ARG TORCH_INDEX_URL=""
ENV PYTHONUNBUFFERED=1 OMP_NUM_THREADS=1
WORKDIR /app
RUN apt-get update && apt-get install -y --no-install-recommends gcc g++ && rm -rf /var/lib/apt/lists/*
RUN if [ -n "$TORCH_INDEX_URL" ]; then pip install --no-cache-dir torch==2.13.0 --index-url "$TORCH_INDEX_URL"; \
    else pip install --no-cache-dir torch==2.13.0; fi
COPY pyproject.toml README.md ./
COPY common ./common
COPY services ./services
COPY proctor ./proctor
RUN pip install --no-cache-dir .
VOLUME ["/runs"]
ENTRYPOINT []
CMD ["proctor", "--help"]
