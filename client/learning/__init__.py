"""vilc.client.learning — impedance learning from demonstrations (thesis Algorithm 1, step 3).

:mod:`.dataset` turns execution recordings into samples (no torch needed); :mod:`.models`,
:mod:`.train` and :mod:`.export` need the ``learn`` extra (``pip install -e '.[learn]'``).
"""
