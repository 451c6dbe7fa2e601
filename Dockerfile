# The rig's image: the package (with Rerun and Dask) and its scenarios and campaigns. Every service of docker-compose.yml runs it
# with network_mode: host, so the nodes share the host's vcan0 or its loopback multicast bus.
#
# Build arguments (plain Dockerfile, no BuildKit features: Docker's builders and buildah alike):
#   BASE_IMAGE      any image with Python >= 3.11 and its venv module; default the official
#                   one. Where no registry is reachable, tools/base-image makes one from
#                   Debian's packages.
#   PACKAGE_SOURCE  index: pip installs from the package index (PIP_INDEX_URL if given);
#                   wheelhouse: from ./wheelhouse only, no network (tools/wheelhouse fills it).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE} AS install
ARG PACKAGE_SOURCE=index
ARG PIP_INDEX_URL
ENV PYTHONDONTWRITEBYTECODE=1 PIP_DISABLE_PIP_VERSION_CHECK=1 MPLBACKEND=Agg \
    PATH=/opt/venv/bin:$PATH
# A venv of its own: Debian's Python refuses system-wide installs (PEP 668).
RUN python3 -m venv /opt/venv
WORKDIR /work
COPY wheelhouse ./wheelhouse
COPY pyproject.toml README.md ./
COPY dbc ./dbc
COPY suspension_hil ./suspension_hil
COPY plant_rt ./plant_rt
COPY controller_rt ./controller_rt
RUN case "$PACKAGE_SOURCE" in \
      index) pip install --no-cache-dir ".[trace,cluster]" ;; \
      wheelhouse) pip install --no-cache-dir --no-index --find-links ./wheelhouse \
                  ".[trace,cluster]" ;; \
      *) echo "build argument PACKAGE_SOURCE=$PACKAGE_SOURCE: expected index or wheelhouse" >&2; \
         exit 2 ;; \
    esac
# numba's cache of the compiled step (suspension_hil.kernel) in the image, so that no node
# compiles when it starts (it recompiles only on a CPU whose features differ). From / : in
# /work, `import suspension_hil` is the source tree, whose cache the image does not keep.
RUN cd / && python -c "from suspension_hil import kernel; kernel.warm_plant(); kernel.warm_controller()" && \
    python -c "from suspension_hil.sim import batch; batch.warm()"

# The image itself: the base and the venv, without the wheelhouse or the build's sources.
FROM ${BASE_IMAGE}
ENV PYTHONDONTWRITEBYTECODE=1 PIP_DISABLE_PIP_VERSION_CHECK=1 MPLBACKEND=Agg \
    PATH=/opt/venv/bin:$PATH
COPY --from=install /opt/venv /opt/venv
WORKDIR /work
COPY scenarios ./scenarios
COPY campaigns ./campaigns
CMD ["hil", "--help"]
