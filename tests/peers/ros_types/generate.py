"""Generates the C, type-support and Python sources of the interface packages
under tests/peers/ros_types (types the test peer needs that PyPI does not carry),
with the rosidl generators that are on PyPI.

Usage: python generate.py <package dir> <output dir>

`rosidl generate` would do this, but PyPI's ROS wheels register each
generator twice (an egg-info beside the dist-info), which rosidl_cli refuses;
so this calls the same extensions by hand, in the order colcon would.
"""

import os
import pathlib
import sys

# The generators find their templates through the ament index of the venv.
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

from rosidl_cli.command.hash.api import generate_type_hashes
from rosidl_cli.command.translate.api import translate
from rosidl_generator_c.cli import GenerateC
from rosidl_generator_py.cli import GeneratePython
from rosidl_typesupport_c.cli import GenerateCTypesupport
from rosidl_typesupport_fastrtps_c.cli import GenerateFastRTPSCTypesupport
from rosidl_typesupport_introspection_c.cli import GenerateIntrospectionCTypesupport

# The type supports a Python client needs under rmw_fastrtps_cpp (and the
# introspection one, which every rmw can fall back on).
TYPESUPPORTS = ["rosidl_typesupport_fastrtps_c", "rosidl_typesupport_introspection_c"]


def main():
    package_dir = pathlib.Path(sys.argv[1]).resolve()
    out = pathlib.Path(sys.argv[2]).resolve()
    share = pathlib.Path(sys.argv[3]).resolve()
    package = package_dir.name
    files = sorted(str(p.relative_to(package_dir)) for p in package_dir.glob("*/*") if p.suffix in (".msg", ".srv"))
    interfaces = [f"{package_dir}:{f}" for f in files]
    include = [str(share)]
    idl = translate(
        package_name=package,
        interface_files=interfaces,
        include_paths=include,
        output_format="idl",
        output_path=out / "idl",
    )
    hashes = generate_type_hashes(package_name=package, interface_files=idl, include_paths=include, output_path=out / "type_description")
    GenerateC("c").generate(package, idl, include, out / "c", hashes)
    GenerateFastRTPSCTypesupport("fastrtps_c").generate(package, idl, include, out / "fastrtps_c")
    GenerateIntrospectionCTypesupport("introspection_c").generate(package, idl, include, out / "introspection_c")
    GenerateCTypesupport("c", typesupport_implementations=TYPESUPPORTS).generate(package, idl, include, out / "typesupport_c")
    GeneratePython("py", typesupport_implementations=["rosidl_typesupport_c"] + TYPESUPPORTS).generate(
        package, idl, include, out / "py"
    )


if __name__ == "__main__":
    main()
