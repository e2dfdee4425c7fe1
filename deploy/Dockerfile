# The F-Cooper image: one Python package holds edge-server, vehicle-client, netem and fcooper, so
# compose runs the edge, the link and the fleet from this one image. CPU torch; the shipped lite
# weights come inside the package (fcooper/weights/lite.pt); settings by FCOOPER_EDGE_* variables
# (docs/edge.md). Build from the repository root:
#
#   docker build -f deploy/Dockerfile -t fcooper-edge .
#   docker build --network host --build-arg BASE=localhost/fcooper-base:bookworm \
#       --build-arg TORCH_INDEX= --build-arg PIP_SOURCES=http://127.0.0.1:3141 ...   # no registry
#
# BASE must provide python3 (>= 3.10) with its venv module: the slim Python image does, and so
# does the local debootstrap base of deploy/base.sh (python3, python3-venv). TORCH_INDEX empty:
# torch from pip's own configuration. PIP_SOURCES: the machine's pip configuration served on
# loopback by deploy/pip_sources.py (index, local wheels, CA bundle), used for this build only.
ARG BASE=python:3.11-slim-bookworm
FROM ${BASE}

ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
# Same pin as pyproject.toml.
ARG TORCH_SPEC="torch>=2.3,<2.14"

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/fcooper/venv/bin:$PATH

RUN python3 -m venv /opt/fcooper/venv

# The machine's pip configuration, where one is served (deploy/pip_sources.py), for the build's
# pip only: an ARG is in every RUN's environment but not in the image; the files go below.
ARG PIP_SOURCES=
RUN if [ -n "$PIP_SOURCES" ]; then \
        mkdir -p /etc/fcooper-pip && python3 -c "import sys, urllib.request as u; \
[u.urlretrieve(sys.argv[1] + '/' + n, '/etc/fcooper-pip/' + n) for n in ('pip.conf', 'ca.pem')]" \
            "$PIP_SOURCES"; \
    fi
ARG PIP_CONFIG_FILE=/etc/fcooper-pip/pip.conf

# torch first and on its own layer: from PyTorch's CPU index, since PyPI's default build pulls
# GBs of CUDA libraries a CPU edge never loads.
RUN if [ -n "$TORCH_INDEX" ]; then \
        pip install --index-url "$TORCH_INDEX" "$TORCH_SPEC"; \
    else \
        pip install "$TORCH_SPEC"; \
    fi

# The other dependencies, read from pyproject.toml, so that editing the source keeps this layer.
WORKDIR /opt/fcooper/src
COPY pyproject.toml README.md ./
RUN python3 -c "import tomllib; \
print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt "$TORCH_SPEC" \
    && rm /tmp/requirements.txt

COPY fcooper ./fcooper
COPY edge_server ./edge_server
COPY vehicle_client ./vehicle_client
COPY netem ./netem
# --no-deps: everything is in place; a non-editable install copies the weights into the venv.
RUN pip install --no-deps . \
    && python3 -c "from fcooper.model.weights import SHIPPED_WEIGHTS as w; \
assert w.is_file() and w.stat().st_size > 100_000, f'no shipped weights at {w}'" \
    && rm -rf /opt/fcooper/src /etc/fcooper-pip

COPY deploy/fleet/ /opt/fcooper/bin/

# Non-root; the volume mount points exist and belong to it, so that fresh named volumes
# (which take the image's ownership) are writable.
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/fcooper --no-create-home fcooper \
    && mkdir -p /var/lib/fcooper/edge-keys /var/lib/fcooper/edge-state /var/lib/fcooper/fleet \
    && chown -R fcooper:fcooper /var/lib/fcooper \
    && chmod 0755 /opt/fcooper/bin/*.sh
USER fcooper
WORKDIR /var/lib/fcooper

ENV FCOOPER_EDGE_HOST=0.0.0.0 \
    FCOOPER_EDGE_PORT=8000 \
    FCOOPER_EDGE_KEYS_DIR=/var/lib/fcooper/edge-keys
EXPOSE 8000

# No curl in slim images: the standard library asks /healthz (which never waits on inference).
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python3", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('FCOOPER_EDGE_PORT', '8000') + '/healthz', timeout=4)"]

CMD ["edge-server", "serve"]
