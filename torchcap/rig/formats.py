"""Identity of torchcap's own template file (``Template.save`` / ``Template.load_npz``)."""

NATIVE_FORMAT = "torchcap-template"
"""The ``format`` entry of a torchcap template ``.npz``."""

NATIVE_VERSION = 1
"""Its ``version`` entry."""
