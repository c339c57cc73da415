# Generated from the params dataclasses by `python -m shared.docs`: the defaults of every
# section (the paper's Table 1 where it gives one). Copy it to start your own config file.
bus:
  mode: peer
  listen:
  - tcp/127.0.0.1:0
  connect:
  - tcp/127.0.0.1:7447
  multicast_scouting: false
  prefix: doorway
  robot: tb3
  router_listen:
  - tcp/127.0.0.1:7447
run:
  family: house
  seed: 1
  layout_file: ''
  start_index: 0
  window_s: 300.0
  lockstep: true
  lockstep_timeout_s: 1.0
  sync_timeout_s: 2.0
echo:
  reply: true
