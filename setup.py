"""The one compiled module (control_core/_hierarchy.cpp: the controller's level loop on Eigen).

Everything else is in pyproject.toml. Eigen's headers come from the cmeel-eigen
wheel (the same Eigen that Pinocchio's wheels are built on), a build requirement.
"""

from importlib.metadata import distribution

from setuptools import Extension, setup


def eigen_include() -> str:
    return str(distribution("cmeel-eigen").locate_file("cmeel.prefix/include/eigen3"))


setup(
    ext_modules=[
        Extension(
            "control_core._hierarchy",
            sources=["control_core/_hierarchy.cpp"],
            include_dirs=[eigen_include()],
            language="c++",
            extra_compile_args=["-std=c++17", "-O3", "-DNDEBUG", "-fvisibility=hidden"],
        )
    ]
)
