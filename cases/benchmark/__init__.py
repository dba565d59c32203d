"""Known-answer benchmark cases: scenes whose exact solution is written down next to them.

``skinsim bench`` (:mod:`skinsim.bench`) measures each integrator's error against these answers.
Each module has a docstring with the maths, a frozen ``Params`` dataclass, ``build(params) ->
skinsim.simulate.Scene``, ``exact(scene, t)`` (the closed form of what the bench compares),
``exact_offset(scene, times)`` (the closed form of the offset the bench reports) and ``check(scene,
frames)``:

- :mod:`.plucked_limb`: the jiggling limb's flesh released from its lowest vibration mode;
- :mod:`.sliding_plane`: a flat skin over a plane that slides and lifts under it.

They are reachable by import path (``skinsim.cases.benchmark.plucked_limb``); importing this package
imports neither.
"""
