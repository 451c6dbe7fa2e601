# The rig's image: the package and its scenarios. Both services of docker-compose.yml run it
# with network_mode: host, so they share the host's vcan0 or its loopback multicast bus.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PIP_DISABLE_PIP_VERSION_CHECK=1 MPLBACKEND=Agg
WORKDIR /work
COPY pyproject.toml README.md ./
COPY dbc ./dbc
COPY suspension_hil ./suspension_hil
COPY plant_rt ./plant_rt
COPY controller_rt ./controller_rt
RUN pip install --no-cache-dir ".[trace]"
COPY scenarios ./scenarios
CMD ["hil", "--help"]
