"""Scale-out on Ray: experiments and sweeps as Ray Tune trials, sharded evaluation as Ray
tasks, and rollouts of one training run on Ray actors (the ``cluster`` extra).

Nothing in :mod:`mapless.train` imports this package at module import time, and nothing here
imports ``ray`` at module import time either: without the extra every command works as
before, and the options that need Ray stop with one line naming the extra
(:func:`~mapless.train.distributed.cluster.require_ray`).

Modules: :mod:`.cluster` (connecting to an embedded or remote Ray, token auth, node ids),
:mod:`.trials` (the Tune trainable that runs one :class:`~mapless.train.trainer.Trainer`),
:mod:`.experiment` (``mapless experiment paper --ray``), :mod:`.sweep` (``mapless sweep``),
:mod:`.evaluation` (``mapless eval --ray``), :mod:`.rollouts`
(``mapless train --rollout-workers N --ray``).
"""
