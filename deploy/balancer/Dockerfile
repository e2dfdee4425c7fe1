# nginx in front of the edge replicas (compose.scale.yaml), its configuration baked in. The
# official image; deploy/balancer/Dockerfile.debian builds the same from Debian's nginx-light.
ARG BASE=nginx:1.26-bookworm
FROM ${BASE}
COPY nginx.conf /etc/nginx/nginx.conf
EXPOSE 8000
CMD ["nginx", "-g", "daemon off;"]
