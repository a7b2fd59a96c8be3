"""Training and evaluation scripts for ``recog``; not built yet (issue 5)."""
