"""The stages of training, one per module; :mod:`isotrack.train` runs them in order.

* :mod:`.data` - load a dataset's split, subsample, standardise (data preparation);
* :mod:`.linear` - the closed-form least-squares fit of ``linear``;
* :mod:`.loop` - the PyTorch loop: Adam, early stopping, RNG state;
* :mod:`.checkpoint` - the per-epoch checkpoint that makes a run resumable bit for bit;
* :mod:`.inference` - PyTorch inference on raw features and the LSTM's rollout.

The offset fit, which follows training, is :func:`isotrack.evaluate.fit_offset`.
"""
