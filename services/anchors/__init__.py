"""Temporal doorway anchors fused from verified observations (the paper's eq. 7-12)."""
