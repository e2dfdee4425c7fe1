# Redis for the scale-out stack (compose.scale.yaml): the state several edge replicas share
# (edge_server.shared). The official image; deploy/redis/Dockerfile.debian builds the same from
# Debian's package for machines with an apt mirror but no image registry.
ARG BASE=redis:7.0-bookworm
FROM ${BASE}
