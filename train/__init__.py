"""mapless.train: PPO training of the mapless navigation policy (PyTorch, CPU).

Modules:
    models      ObsNormalizer, ActorCritic (residual / vanilla), the deployable policy module.
    checkpoint  atomic, safe-to-load checkpoints carrying the contract fingerprint.
    ppo         GAE, PPO losses, rollout buffer and the update step.
    trainer     the training loop (evaluation protocol, stopping, logging, resume).
    evaluate    deterministic evaluation of a policy on a scenario or map.

Importing this package imports nothing heavy; import the submodules you need.
"""
