# One image for every quill service: `docker compose` picks the command per container.
FROM python:3.11-slim

COPY --from=ghcr.io/astral-sh/uv:0.13 /uv /uvx /usr/local/bin/

ENV UV_COMPILE_BYTECODE=1 \
    UV_LINK_MODE=copy \
    UV_PROJECT_ENVIRONMENT=/opt/quill \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg \
    PATH=/opt/quill/bin:$PATH

WORKDIR /app

# Dependencies first (cached while only the code changes), then the project itself.
COPY pyproject.toml uv.lock ./
RUN uv sync --frozen --no-dev --no-install-project

COPY README.md ./
COPY shared ./shared
COPY services ./services
RUN uv sync --frozen --no-dev

RUN useradd --create-home --uid 10001 quill \
    && mkdir -p /models /recordings /data \
    && chown quill /models /recordings
USER quill

VOLUME ["/models", "/recordings"]
CMD ["quill", "--help"]
