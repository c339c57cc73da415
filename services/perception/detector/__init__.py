"""The learned doorway detector at run time: network, decoding, score calibration, weights.

``load_detector()`` returns the shipped :class:`~services.perception.detector.model.Detector`;
torch is imported only when it is called, so importing this package stays cheap. Its data,
training and evaluation are :mod:`training.detector`.
"""

from __future__ import annotations


def load_detector(path=None):
    """The shipped detector (``Detector.load(path)``); ``detect(rgb) -> (boxes, scores)``."""
    from services.perception.detector.model import Detector

    return Detector.load(path)
