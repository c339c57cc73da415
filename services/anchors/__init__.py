"""Temporal doorway anchors fused from verified observations (eq. 7-12, issue 6)."""
