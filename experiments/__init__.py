"""Experiments of the paper: ``train`` (section 4, the visual maze, RLJC beside RLVC)."""
