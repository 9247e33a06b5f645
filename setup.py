"""The package's one compiled module, the bush warm start's kernels (Cython), built at install.

Everything else is in pyproject.toml. The extension is optional: where it cannot be built
(no C compiler), the install goes on and the network solver starts its cold solves with its
interior point instead (``bimodal.strategies.network._warm_kernel``).
"""

from setuptools import Extension, setup

try:
    from Cython.Build import cythonize
except ImportError:  # (a build without its build requirements, e.g. --no-build-isolation)
    ext_modules = []
else:
    ext_modules = cythonize([Extension("bimodal.strategies._bush", ["src/bimodal/strategies/_bush.pyx"])],
                            compiler_directives={"language_level": 3})
    for ext in ext_modules:
        ext.optional = True  # (set after cythonize, which does not carry it over)

setup(ext_modules=ext_modules)
