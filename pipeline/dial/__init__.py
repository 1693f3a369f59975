"""The dial refinement's steps (:mod:`pipeline.refine` runs them; its docstring
describes each)."""
