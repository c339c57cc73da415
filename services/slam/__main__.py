from services.slam.service import SlamService
from shared.service import main

raise SystemExit(main(SlamService))
