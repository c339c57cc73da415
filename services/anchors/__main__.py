from services.anchors.service import AnchorsService
from shared.service import main

raise SystemExit(main(AnchorsService))
