"""The emulator's orchestrator: scenario -> robot processes -> convergence -> results.

``orchestrator.runner`` (the run), ``orchestrator.router`` (the Zenoh router),
``orchestrator.cli`` (``swarm run``), ``orchestrator.scenario`` (scenario files) and
``orchestrator.recording`` (the Rerun recording). See ``robot_agent`` for the protocol.
"""
