"""The viser labeling and review app (not built yet: see the labeler issue)."""
