# docker compose up: the two-ECU rig, one container per node, on the default scenario.
# network_mode: host lets both share the host's vcan0 (socketcan) or, without it, the
# interface-local multicast bus that never leaves the host. Each node writes its files to
# ./runs/compose; `hil rig` is the same run with the launcher, CAN log and report around it.
x-node: &node
  build: .
  image: suspension-hil:latest
  network_mode: host
  volumes:
    - ./runs:/work/runs

services:
  controller:
    <<: *node
    command: ["python", "-m", "rig.nodes", "controller",
              "--scenario", "scenarios/rig_iso_c.toml", "--out", "runs/compose"]
  plant:
    <<: *node
    depends_on: [controller]
    command: ["python", "-m", "rig.nodes", "plant",
              "--scenario", "scenarios/rig_iso_c.toml", "--out", "runs/compose"]
