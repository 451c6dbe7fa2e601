# docker compose up: the two-ECU rig, one container per node, on the default scenario, with
# Rerun's web viewer live at http://127.0.0.1:9090/?url=rerun%2Bhttp://127.0.0.1:9876/proxy
# network_mode: host lets the nodes share the host's vcan0 (socketcan) or, without it, the
# interface-local multicast bus that never leaves the host; the viewer binds 127.0.0.1 only.
# Each node writes its files to ./runs/compose; `hil rig` is the same run with the launcher,
# CAN log and report around it.
x-node: &node
  build: .
  image: suspension-hil:latest
  network_mode: host
  volumes:
    - ./runs:/work/runs

services:
  rerun:
    <<: *node
    command: ["sh", "-c", "python -m rerun_cli analytics disable >/dev/null &&
              exec python -m rerun_cli --serve-web --bind 127.0.0.1 --port 9876
              --web-viewer-port 9090"]
  controller:
    <<: *node
    depends_on: [rerun]
    command: ["python", "-m", "suspension_hil.rig.nodes", "controller",
              "--scenario", "scenarios/rig_iso_c.toml", "--out", "runs/compose",
              "--viewer-url", "rerun+http://127.0.0.1:9876/proxy"]
  plant:
    <<: *node
    depends_on: [controller]
    command: ["python", "-m", "suspension_hil.rig.nodes", "plant",
              "--scenario", "scenarios/rig_iso_c.toml", "--out", "runs/compose",
              "--viewer-url", "rerun+http://127.0.0.1:9876/proxy"]
