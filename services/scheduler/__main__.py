from services.scheduler.service import SchedulerService
from shared.service import main

raise SystemExit(main(SchedulerService))
