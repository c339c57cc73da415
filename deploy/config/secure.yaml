# The secure profile (README "Deploying across hosts"): every process a Zenoh client
# of the stack's router over mutual TLS, each with its own identity's certificate from
# `doorway certs --out certs`, and the router's access-control list (shared.security.GRANTS).
# Use it as the configuration file: `doorway run --config deploy/config/secure.yaml ...`;
# every other section keeps its defaults. A relative certs_dir is taken from the current
# directory; the run folder's config.yaml names it absolute.
bus:
  mode: client
  listen: []
  connect:
  - tls/127.0.0.1:0
  router_listen:
  - tls/127.0.0.1:0
  gossip_scouting: false
  security:
    enabled: true
    certs_dir: certs
