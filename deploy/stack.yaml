# The processes of one stack, in start order (lower priority starts first, stops last).
# `doorway up` renders deploy/supervisord.conf.tmpl with these into the run folder.
# Every module must run as `python -m <module>`: one that cannot is a start-up error of
# `doorway up` and the runner, never a process that exits 0.
programs:
  - {name: router,     module: shared.router,        priority: 10}
  - {name: sim_bridge, module: sim_bridge,           priority: 20, service: sim}
  - {name: slam,       module: services.slam,        priority: 30}
  - {name: perception, module: services.perception,  priority: 30}
  - {name: anchors,    module: services.anchors,     priority: 30}
  - {name: mapping,    module: services.mapping,     priority: 30}
  - {name: navigator,  module: services.navigator,   priority: 30}
  - {name: scheduler,  module: services.scheduler,   priority: 40}
  - {name: recorder,   module: services.recorder,    priority: 50}
  # Diagnostics, started only when named: `doorway up --only router,echo`.
  - {name: echo,       module: shared.echo,          priority: 30, optional: true}
