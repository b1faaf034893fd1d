"""The emulator's orchestrator: scenario -> robot processes -> convergence -> results.

``orchestrator.runner`` (the run: coordinates the others), ``orchestrator.router`` (the
Zenoh router), ``orchestrator.supervisor`` (robot processes), ``orchestrator.monitor``
(states in, verdicts out), ``orchestrator.nemesis`` (the fault schedule),
``orchestrator.results`` (results.json), ``orchestrator.feed`` and
``orchestrator.recording`` (the Rerun recording), ``orchestrator.cli`` (``swarm run``) and
``orchestrator.scenario`` (scenario files). See ``robot_agent`` for the protocol.
"""
