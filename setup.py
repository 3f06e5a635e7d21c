"""The optional compiled skinning kernel (everything else is configured in pyproject.toml).

Built when a C compiler is present; without one the install goes on and the numpy path, which
gives the same bytes, is used (``optional=True``).
"""
from setuptools import Extension, setup

setup(ext_modules=[Extension("mhr_cli._skin_kernel", ["mhr_cli/_skin_kernel.c"], optional=True,
                             extra_compile_args=["-O3", "-ffp-contract=off", "-fno-fast-math"])])
