"""The doorway detector's data, training and evaluation: simulator labels and renders, the
training loop, the held-out scores. The network, its decoding and the shipped weights are the
runtime's (:mod:`services.perception.detector`); this package writes the weights there."""
