"""Perception: doorway candidates from RGB-D frames, screened by image heuristics and the
depth/plane geometry gate, located in the world frame."""
