# fusion-planner service image: docker build -t fusion-planner . && docker run -p 8000:8000 fusion-planner
# The install steps are the README's (`pip install .`), split so dependencies get their own layer.

FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
# 1. dependencies only: the project's metadata with empty packages, so this layer survives source edits
COPY pyproject.toml README.md ./
RUN mkdir planner service clients \
    && touch planner/__init__.py service/__init__.py clients/__init__.py \
    && pip install --no-cache-dir "./[redis]"
# 2. the source
COPY planner planner
COPY service service
COPY clients clients
RUN pip install --no-cache-dir --no-deps --force-reinstall .

FROM python:3.11-slim
# the address and port as settings, not flags (a flag overrides its variable: `docker run -e FUSION_PORT=9000`
# would still listen on 8000)
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/var/cache/numba \
    FUSION_HOST=0.0.0.0 \
    FUSION_PORT=8000
RUN useradd --create-home --uid 10001 planner \
    && mkdir -p /var/cache/numba \
    && chown planner:planner /var/cache/numba
COPY --from=build /opt/venv /opt/venv
USER 10001
WORKDIR /home/planner
# Compile every numba kernel a worker loads now (its warm-up: plans, costmaps, validations, patches; and its
# builder thread's), so a new container is ready in seconds and compiles nothing (the cache is in the image).
RUN python -c "from service import _worker, preprocess; _worker.warm_up(); preprocess.warm_up_builders()"
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ['FUSION_PORT'] + '/healthz', timeout=2)"]
CMD ["fusion-planner", "serve"]
