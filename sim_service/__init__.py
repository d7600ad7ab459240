"""Simulator service: the MuJoCo world, throws, ground truth and judging."""
