"""The learners of the Chinese-strokes papers: 001's GAN calligraphy robot and 002's LSTM
closed-loop writer.

* :mod:`hitl.strokes.adversarial`: what both share: the batch baselines of the REINFORCE step,
  the discriminator's loss and step, the reward, the learner's seeding and optimisers;
* :mod:`hitl.strokes.gan`: paper 001's MLP generator over pixel positions and widths;
* :mod:`hitl.strokes.lstm`: paper 002's LSTM that writes one point per loop, watching the board.

They use none of ``hitl``'s preference machinery (paper 000's); a learner sees the robot only as
``write(points [B, n, 3]) -> WriteResult`` (any :class:`sim.writer.Writer`'s ``write``).
"""
