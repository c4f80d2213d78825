"""Export of kneepipe's knee models to musculoskeletal simulation formats (docs/export.md).

- :mod:`kneepipe.export.tables`: the joint functions of one model as tables on knots (pure
  numerics, no OpenSim).
- :mod:`kneepipe.export.opensim`: an OpenSim model built from those tables (OpenSim imported
  lazily: ``import kneepipe`` works without it).
- :mod:`kneepipe.export.anybody`: the TF and PF joints as AnyScript text from those tables
  (not runnable here; docs/export.md says what a user adapts).
- :mod:`kneepipe.export.study`: ``kneepipe export``: reads a study's outputs, checks them and
  writes the files.
"""
