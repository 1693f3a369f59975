"""The top floor: the viser labeling and review app (:mod:`labeler.app`, its GUI-free
model :mod:`labeler.model`) and the ``gauge`` command (:mod:`labeler.cli`)."""
