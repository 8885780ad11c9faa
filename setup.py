"""The compiled modules of control_core (each file says why it is compiled).

- control_core/_hierarchy.cpp: the controller's level loop, on Eigen;
- control_core/_constraints.cpp: the constrained actuated dynamics of a tick, on Eigen;
- control_core/_dynamics.cpp: the per-tick model terms and the tasks' kinematics, on Pinocchio's
  C++ API, header-only (nothing links against Pinocchio's libraries).

Their Python interface is pybind11's (control_core/_binding.hpp: its Eigen casters, read-only views of the
kernels' output blocks, the project's exceptions). Everything else is in pyproject.toml. The headers come
from pybind11 and from the cmeel wheels that Pinocchio's own wheels are built from (libpinocchio,
cmeel-boost, cmeel-eigen), build requirements.
"""

from importlib.metadata import distribution

from pybind11.setup_helpers import Pybind11Extension
from setuptools import setup


def cmeel_include(dist: str) -> str:
    """The include folder of the installed cmeel wheel `dist`."""
    return str(distribution(dist).locate_file("cmeel.prefix/include"))


# -g0: no debug information (Python's own CFLAGS ask for -g, and Pinocchio's templates make that 100 MB);
# Pybind11Extension adds -g0 too, but not where CFLAGS carry -g, so it is asked for here whatever the
# environment. Pybind11Extension also adds the C++ standard (cxx_std) and -fvisibility=hidden.
FLAGS = ["-O3", "-g0", "-DNDEBUG"]
# Pinocchio's joint variant needs boost's MPL and fusion limits raised (what its CMake target exports).
PINOCCHIO_DEFINES = [
    ("BOOST_MPL_LIMIT_LIST_SIZE", "30"),
    ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
    ("BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", None),
    ("BOOST_FUSION_INVOKE_MAX_ARITY", "12"),
]

EIGEN = cmeel_include("cmeel-eigen") + "/eigen3"


def extension(name: str, include_dirs: list[str], **options) -> Pybind11Extension:
    """The extension control_core.`name` from control_core/`name`.cpp, C++17 with FLAGS."""
    return Pybind11Extension(
        f"control_core.{name}",
        sources=[f"control_core/{name}.cpp"],
        depends=["control_core/_binding.hpp"],
        include_dirs=include_dirs,
        cxx_std=17,
        extra_compile_args=FLAGS,
        **options,
    )


setup(
    # The three build side by side (at most two compilers: these machines have two cores).
    options={"build_ext": {"parallel": 2}},
    ext_modules=[
        extension("_hierarchy", [EIGEN]),
        extension("_constraints", [EIGEN]),
        extension(
            "_dynamics",
            [cmeel_include("libpinocchio"), cmeel_include("cmeel-boost"), EIGEN],
            define_macros=PINOCCHIO_DEFINES,
        ),
    ],
)
