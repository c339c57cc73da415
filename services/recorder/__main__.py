from services.recorder.service import RecorderService
from shared.service import main

raise SystemExit(main(RecorderService))
