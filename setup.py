"""The optional compiled step of the simulated rig (labrig/sim/_step.c; see labrig.sim.kernels).

Everything else is in pyproject.toml. The extension is optional: without a C compiler (or on a
platform without dlopen) the build skips it and the package runs on the numpy reference path.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "labrig.sim._step",
            sources=["labrig/sim/_step.c"],
            # One IEEE operation at a time, as the numpy and Python code it mirrors: no fused
            # multiply-add, no reassociation.
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            libraries=["dl", "m"],
            optional=True,
        ),
    ],
)
