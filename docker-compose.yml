# docker compose up: the two-ECU rig, one container per node, on the default scenario, with
# Rerun's web viewer live at http://127.0.0.1:9090/?url=rerun%2Bhttp://127.0.0.1:9876/proxy
# network_mode: host lets the nodes share the host's vcan0 (socketcan) or, without it, the
# interface-local multicast bus that never leaves the host; the viewer binds 127.0.0.1 only.
# Each node writes its files to ./runs/compose; `hil rig` is the same run with the launcher,
# CAN log and report around it. The same file runs with podman (README "docker compose").
#
# Settings from the environment (or an .env file), all optional:
#   HIL_BASE_IMAGE      the image's base (default python:3.11-slim; tools/base-image makes one)
#   HIL_PACKAGE_SOURCE  index (default) or wheelhouse (tools/wheelhouse fills ./wheelhouse)
#   HIL_SCENARIO        the scenario both nodes run, a path inside /work (default below)
#   HIL_RUNS            the host folder mounted at /work/runs (default ./runs)
#   HIL_CAMPAIGN        the campaign spec of the dask profile (default campaigns/smoke.toml)
#   HIL_CPU_RT_RUNTIME  each node's SCHED_FIFO time per second (e.g. 450ms) where cgroups ration it (cgroup
#                       v1 with real-time group scheduling; 0ms, the default, asks for none)
x-node: &node
  build:
    context: .
    args:
      BASE_IMAGE: ${HIL_BASE_IMAGE:-python:3.11-slim}
      PACKAGE_SOURCE: ${HIL_PACKAGE_SOURCE:-index}
  image: suspension-hil:latest
  network_mode: host
  volumes:
    - ${HIL_RUNS:-./runs}:/work/runs
  # SCHED_FIFO and mlockall for the nodes' loops (each node reports what it was refused)
  cap_add: [SYS_NICE, IPC_LOCK]

services:
  rerun:
    <<: *node
    command: ["sh", "-c", "python -m rerun_cli analytics disable >/dev/null &&
              exec python -m rerun_cli --serve-web --bind 127.0.0.1 --port 9876
              --web-viewer-port 9090"]
  controller:
    <<: *node
    cpu_rt_runtime: ${HIL_CPU_RT_RUNTIME:-0ms}   # SCHED_FIFO time per second (cgroup v1 RT hosts)
    depends_on: [rerun]
    command: ["python", "-m", "suspension_hil.rig.nodes", "controller",
              "--scenario", "${HIL_SCENARIO:-scenarios/rig_iso_c.toml}", "--out", "runs/compose",
              "--viewer-url", "rerun+http://127.0.0.1:9876/proxy"]
  plant:
    <<: *node
    cpu_rt_runtime: ${HIL_CPU_RT_RUNTIME:-0ms}   # SCHED_FIFO time per second (cgroup v1 RT hosts)
    depends_on: [controller]
    command: ["python", "-m", "suspension_hil.rig.nodes", "plant",
              "--scenario", "${HIL_SCENARIO:-scenarios/rig_iso_c.toml}", "--out", "runs/compose",
              "--viewer-url", "rerun+http://127.0.0.1:9876/proxy"]

  # The dask profile: a campaign on a Dask cluster (README "Campaigns"), not started by a plain
  # `up`: `docker compose up dask-scheduler dask-worker campaign`. Scheduler and workers listen
  # on 127.0.0.1 only; to scale out, run more workers (or hosts) against the scheduler.
  dask-scheduler:
    <<: *node
    profiles: [dask]
    command: ["dask", "scheduler", "--host", "127.0.0.1", "--port", "8786", "--no-dashboard",
              "--dashboard-address", "127.0.0.1:8787"]   # its health routes, loopback only
  dask-worker:
    <<: *node
    profiles: [dask]
    depends_on: [dask-scheduler]
    command: ["dask", "worker", "tcp://127.0.0.1:8786", "--host", "127.0.0.1",
              "--nworkers", "2", "--nthreads", "1", "--no-dashboard",
              "--dashboard-address", "127.0.0.1:0"]
  campaign:
    <<: *node
    profiles: [dask]
    depends_on: [dask-worker]
    command: ["hil", "campaign", "${HIL_CAMPAIGN:-campaigns/smoke.toml}", "--out",
              "runs/campaign", "--scheduler", "tcp://127.0.0.1:8786"]
