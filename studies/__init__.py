"""Runnable experiments (``python -m studies.ten_users`` and the strokes studies), metrics
(FID/KID) and reports."""
