from services.perception.service import PerceptionService
from shared.service import main

raise SystemExit(main(PerceptionService))
