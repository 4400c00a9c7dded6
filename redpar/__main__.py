"""``python -m redpar``: the ``redpar`` command (:func:`redpar._entry.main`)."""

from redpar._entry import main

main()
