"""scikit-fem weak forms of skinsim (importable as ``skinsim.forms``)."""
