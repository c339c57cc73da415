from shared.service import main
from sim_bridge.service import SimBridgeService

raise SystemExit(main(SimBridgeService))
