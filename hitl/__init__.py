"""The learner: G, D and H networks, losses, policy, pair selection, feedback sources, the
comparison log and the training loops of Algorithms 1 and 2 (paper 000).

``hitl`` sees a user only through the answers of a feedback source: it never imports
``oracles`` or ``studies``.
"""
