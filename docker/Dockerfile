# Driver and worker image for gpnet-datagen (the same image runs the Ray head and workers).
# Build from the repository root:  docker build -f docker/Dockerfile -t gpnet-datagen:0.2.0 .

# ---- build: wheels for the package and its dependencies (build tools stay in this stage)
FROM python:3.11.11-slim-bookworm AS build
RUN apt-get update \
    && apt-get install -y --no-install-recommends build-essential \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY pyproject.toml README.md constraints.txt __init__.py ./
COPY datagen ./datagen
COPY workers ./workers
COPY schemas ./schemas
COPY render ./render
COPY storage ./storage
# the exact versions of constraints.txt: the image makes the same bytes as the tests' pins
RUN pip wheel --no-cache-dir --wheel-dir /wheels -c constraints.txt ".[s3]"

# ---- runtime: the package installed from wheels, no compilers, a non-root user
FROM python:3.11.11-slim-bookworm
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home --uid 1000 ray
COPY --from=build /wheels /wheels
COPY constraints.txt /tmp/constraints.txt
RUN pip install --no-cache-dir --no-index --find-links /wheels -c /tmp/constraints.txt \
        "gpnet-datagen[s3]" \
    && rm -rf /wheels /tmp/constraints.txt
USER ray
WORKDIR /home/ray
ENV RAY_USAGE_STATS_ENABLED=0 \
    PYTHONUNBUFFERED=1
# Token authentication stays on: supply the cluster's token as RAY_AUTH_TOKEN (a secret).
ENTRYPOINT ["datagen"]
CMD ["run", "--help"]
