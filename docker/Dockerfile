# auvfleet: every process of a run (router, world, agent) from one image.
#   docker build -f docker/Dockerfile -t auvfleet:latest .      (the repository root is the context)
#   docker run --rm auvfleet:latest plan /app/examples/example3.toml
#   docker run --rm -v auvfleet-runs:/runs auvfleet:latest run /app/examples/example3.toml --out /runs/example3
# docker/compose.yaml (written by `auvfleet compose`) runs one container per process.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg

# Install the project (not editable) from a copy of the sources, then drop the copy:
# the image runs the installed package, never the build context.
WORKDIR /src
COPY pyproject.toml README.md LICENSE ./
COPY protocol/ protocol/
COPY mission/ mission/
COPY agents/ agents/
COPY world/ world/
COPY auvfleet/ auvfleet/
COPY examples/ examples/
RUN pip install --no-cache-dir . \
 && cd / && rm -rf /src \
 && auvfleet --help > /dev/null

WORKDIR /app
COPY examples/ /app/examples/

# A non-root user that owns /runs; a new named volume mounted there inherits the owner.
RUN useradd --create-home --uid 1000 --shell /usr/sbin/nologin auv \
 && mkdir -p /runs \
 && chown auv:auv /runs
USER auv
VOLUME ["/runs"]

ENTRYPOINT ["auvfleet"]
CMD ["--help"]
