"""The optional compiled parts: the simulated rig's step (labrig/sim/_step.c; see
labrig.sim.kernels), the control law's tick (labrig/control/_law.c; see labrig.control.law), and
Sample.from_packed's clean case with the read_tick converter (drivers/_sample.c; see
drivers.sample.kernel_status).

Everything else is in pyproject.toml. The extensions are optional: without a C compiler (or on a
platform without dlopen) the build skips them and the package runs on the numpy reference path.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "labrig.sim._step",
            sources=["labrig/sim/_step.c"],
            include_dirs=["drivers"],        # _ndhead.h: numpy's array head, shared
            depends=["drivers/_ndhead.h"],
            # One IEEE operation at a time, as the numpy and Python code it mirrors: no fused
            # multiply-add, no reassociation.
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            libraries=["dl", "m"],
            optional=True,
        ),
        Extension(
            "labrig.control._law",
            sources=["labrig/control/_law.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            libraries=["dl"],
            optional=True,
        ),
        Extension(
            "drivers._sample",
            sources=["drivers/_sample.c"],
            depends=["drivers/_ndhead.h"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        ),
    ],
)
