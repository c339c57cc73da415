# The processes of one stack, in start order (lower priority starts first, stops last).
# `doorway up` renders deploy/supervisord.conf.tmpl with these into the run folder.
# `issue` marks a process whose service is not built yet: its entry runs a placeholder that
# says so and exits, so nothing is faked.
programs:
  - {name: router,     module: shared.router,        priority: 10}
  - {name: sim_bridge, module: sim_bridge,           priority: 20, issue: 3, service: sim}
  - {name: perception, module: services.perception,  priority: 30, issue: 6}
  - {name: anchors,    module: services.anchors,     priority: 30, issue: 6}
  - {name: mapping,    module: services.mapping,     priority: 30, issue: 4}
  - {name: navigator,  module: services.navigator,   priority: 30, issue: 4}
  - {name: scheduler,  module: services.scheduler,   priority: 40, issue: 5}
  - {name: recorder,   module: services.recorder,    priority: 50, issue: 7}
  # Diagnostics, started only when named: `doorway up --only router,echo`.
  - {name: echo,       module: shared.echo,          priority: 30, optional: true}
