"""Chinese strokes for papers 001 and 002 (DESIGN decision 9): the world's side of the strokes studies.

KanjiVG (the ``kanjivg`` package, (c) Ulrich Apel, CC BY-SA 3.0, https://kanjivg.tagaini.net)
draws every stroke of about 6,700 characters (and their variant forms) as an SVG path along the
stroke's centreline, in writing order and writing direction, labelled with its CJK stroke type
(``kvg:type``, a character of the Unicode block "CJK Strokes").  One module a concept:

* :mod:`sim.strokes.svg`: SVG path ``d`` attributes to polylines, arc length, resampling;
* :mod:`sim.strokes.types`: the papers' basic strokes (seven over both papers) and the KanjiVG labels that make them;
* :mod:`sim.strokes.kanjivg`: reading the installed KanjiVG files (cached on disk) and the
  distinct strokes of each type;
* :mod:`sim.strokes.dataset`: the real stroke samples, normalised into the writing frame and
  drawn with the project's brush and W(.) (:class:`~sim.strokes.dataset.StrokeSet`,
  :func:`~sim.strokes.dataset.load_strokes`);
* :mod:`sim.strokes.loop_camera`: the camera of paper 002's writing loop.

Nothing is downloaded.  This package re-exports nothing: each name has one home.
"""
