"""Closed-loop evaluation in the simulator: the policy drives the ego, the accident partner keeps its script.

Stage contract: a ``ccot simulate`` root (its ``sim_manifest.json``) and a policy -> per-scenario
metrics, a summary with its protocol card, a closed-loop table and one animated bird's-eye view
per scenario (docs/closed-loop.md). One module per concern: ``scenarios`` (definitions from the
manifest), ``world`` (the lockstep world state), ``controller`` (bicycle model and tracking),
``observe`` (the record a policy receives), ``policies``, ``metrics``, ``animation``, ``report``
(tables) and ``runner`` (the command).
"""
