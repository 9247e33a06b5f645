"""The package's compiled modules (Cython), built at install: the bush warm start's kernels
(``bimodal.strategies._bush``) and the path decomposition's walks (``bimodal._peel``).

Everything else is in pyproject.toml. The extensions are optional: where they cannot be built
(no C compiler), the install goes on without them; the network solver then starts its cold
solves with its interior point (``bimodal.strategies.network._warm_kernel``) and the
decomposition runs its list walks, the same paths more slowly (``bimodal.decomposition._kernel``).
"""

from setuptools import Extension, setup

try:
    from Cython.Build import cythonize
except ImportError:  # (a build without its build requirements, e.g. --no-build-isolation)
    ext_modules = []
else:
    ext_modules = cythonize([Extension("bimodal.strategies._bush", ["src/bimodal/strategies/_bush.pyx"]),
                             Extension("bimodal._peel", ["src/bimodal/_peel.pyx"])],
                            compiler_directives={"language_level": 3})
    for ext in ext_modules:
        ext.optional = True  # (set after cythonize, which does not carry it over)

setup(ext_modules=ext_modules)
