from services.navigator.service import NavigatorService
from shared.service import main

raise SystemExit(main(NavigatorService))
