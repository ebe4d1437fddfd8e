"""Synthetic users: style measurements from images, the answer model, the default panel of ten
and the satisfaction survey.  An oracle sees images only, never the learner."""
