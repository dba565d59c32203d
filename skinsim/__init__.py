"""skinsim: art-directable flesh and sliding skin with biphasic materials, on scikit-fem.

The method is Pixar's Brave skin-and-flesh pipeline (Kautzman, Chong, Coleman, SIGGRAPH 2012 talk
"Stable, Art-Directable Skin and Flesh Using Biphasic Materials"). See ``docs/`` for the theory.
"""

__version__ = "0.1.0"
