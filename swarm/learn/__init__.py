"""Learned bidders for CBBA (thesis chapter V): features, models, PPO training, evaluation.

- ``features``  phi, the partial observation o_i(t) (NumPy, batched over robots), and the
                hand-built reference bidder;
- ``nets``      the one definition of every actor's math (NAM, LSTM, Set Transformer,
                hybrid), run by NumPy at execution and by PyTorch in training; the
                shipped ``.npz`` checkpoint format;
- ``models``    PyTorch actors and the CTDE critic (training only; imports torch);
- ``ppo``       PPO with the shaped reward of eq. 5.2 (``swarm train``);
- ``data``      the training / dev / validation world sets and the cached MILP optima;
- ``evaluate``  the paired evaluation against CBBA (``swarm evaluate``);
- ``footprint`` RSS and start-up of a robot process on the NumPy vs the PyTorch path;
- ``checkpoints/`` the shipped bidders (see its README.md).

The robot-side algorithm is ``swarm.algorithms.learned``; it imports NumPy only.
"""
