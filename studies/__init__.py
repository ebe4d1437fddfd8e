"""Runnable experiments (``python -m studies.ten_users``, ``python -m studies.strokes.gan`` and
``python -m studies.strokes.lstm``), metrics (FID/KID), divergence statistics, reports, scale-out
and the speed report."""
