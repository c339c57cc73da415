"""Scheduler: frontier extraction, doorway-aware utility (eq. 13-14) and goal scheduling."""
