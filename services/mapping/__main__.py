from services.mapping.service import MappingService
from shared.service import main

raise SystemExit(main(MappingService))
