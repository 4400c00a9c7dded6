"""The compiled deploy tick ``redpar.deploy._tick`` (redpar/deploy/_tick.c); the rest is in pyproject.toml.

``pip install -e .`` (``make``'s venv stamp) builds it in place.  The extension is ``optional``: without a C
compiler the install still succeeds and :class:`redpar.deploy.TickController` runs the plain-Python mirror
(``redpar.deploy.controller.TICK_KERNEL == "python"``); the test suite asserts the compiled kernel is there.
``-ffp-contract=off``: no fused multiply-add, so that the kernel's arithmetic is the Python mirror's operation
for operation (the tests compare them bit for bit); no ``-ffast-math`` for the same reason.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "redpar.deploy._tick",
            sources=["redpar/deploy/_tick.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-std=c11"],
            optional=True,
        )
    ]
)
