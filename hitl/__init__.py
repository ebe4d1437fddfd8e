"""The learner: G, D and H networks, the policy, losses, pair selection, preference rounds,
feedback sources, the comparison log and the training loops of Algorithms 1 and 2 (paper 000),
and the learners of the strokes papers 001 and 002 (``hitl.strokes``).

``hitl`` sees a user only through the answers of a feedback source: it never imports
``oracles`` or ``studies``.
"""
