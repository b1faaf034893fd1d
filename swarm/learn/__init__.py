"""Training the learned bidders for CBBA (thesis chapter V): models, PPO, evaluation.

What a robot runs lives beside the other algorithms, and this package builds on it:
``swarm.algorithms.learned`` (the algorithm), ``swarm.algorithms.learned_features`` (phi, the
partial observation, and the hand-built reference bidder) and
``swarm.algorithms.learned_nets`` (the one definition of every actor's math, run by NumPy
at execution and by PyTorch here; the shipped ``.npz`` checkpoint format). Nothing under
``swarm.algorithms`` imports this package.

- ``models``    PyTorch actors and the CTDE critic (training only; imports torch);
- ``ppo``       PPO with the shaped reward of eq. 5.2 (``swarm train``);
- ``data``      the training / dev / validation world sets and the cached MILP optima;
- ``evaluate``  the paired evaluation against CBBA (``swarm evaluate``);
- ``footprint`` RSS and start-up of a robot process on the NumPy vs the PyTorch path;
- ``checkpoints/`` the shipped bidders (see its README.md), read by
                ``swarm.algorithms.learned`` as package data (no import of this package).
"""
