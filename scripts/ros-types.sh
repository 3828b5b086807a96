#!/usr/bin/env bash
# Builds the ROS 2 interface packages the test peer needs that PyPI does not
# carry (tests/peers/ros_types/<package>, our own .msg/.srv files of the wire
# layouts Tandem speaks), for rclpy on rmw_fastrtps_cpp: what colcon and
# rosidl's CMake would do, with the rosidl generators from PyPI and gcc.
#
#   scripts/ros-types.sh <ros venv> <output dir>
#
# The output holds lib/ (the type supports; rclpy's rmw loads them by name,
# so LD_LIBRARY_PATH must name it) and python/ (the package; PYTHONPATH).
set -euo pipefail

venv=$(realpath "$1")
out=$(realpath -m "$2")
here=$(cd "$(dirname "$0")/.." && pwd)
py="$venv/bin/python"
python_include=$("$py" -c "import sysconfig; print(sysconfig.get_paths()['include'])")
numpy_include=$("$py" -c "import numpy; print(numpy.get_include())")
[ -f "$python_include/Python.h" ] || { echo "error: $python_include/Python.h is missing (python3-dev)" >&2; exit 1; }

rm -rf "$out"
mkdir -p "$out/lib" "$out/python"
includes=(-I"$out/include" -I"$venv/include")
for dir in "$venv"/include/*/; do includes+=(-I"$dir"); done
link=(-L"$out/lib" -L"$venv/lib" -Wl,-rpath,"$out/lib" -Wl,-rpath,"$venv/lib")
c_library() { gcc -shared -fPIC -O1 "${includes[@]}" "$@"; }
cxx_library() { g++ -shared -fPIC -O1 -std=c++17 "${includes[@]}" "$@"; }
sources() { find "$1" -name "$2" | sort; }

for package_dir in "$here"/tests/peers/ros_types/*/; do
    package=$(basename "$package_dir")
    gen="$out/generated/$package"
    "$py" "$here/tests/peers/ros_types/generate.py" "$package_dir" "$gen" "$venv/share" >/dev/null 2>&1 \
        || "$py" "$here/tests/peers/ros_types/generate.py" "$package_dir" "$gen" "$venv/share"
    mkdir -p "$out/include/$package"
    for kind in c fastrtps_c introspection_c; do cp -r "$gen/$kind/." "$out/include/$package/"; done
    # The dependencies' libraries: every package here depends on
    # builtin_interfaces, and every service on service_msgs (its events).
    deps() { echo "-lbuiltin_interfaces__$1 -lservice_msgs__$1"; }

    # shellcheck disable=SC2046
    c_library -o "$out/lib/lib${package}__rosidl_generator_c.so" $(sources "$gen/c" '*.c') "${link[@]}" \
        $(deps rosidl_generator_c) -lrosidl_runtime_c -lrcutils
    # shellcheck disable=SC2046
    c_library -o "$out/lib/lib${package}__rosidl_typesupport_introspection_c.so" \
        $(sources "$gen/introspection_c" '*.c') "${link[@]}" -l"${package}__rosidl_generator_c" \
        $(deps rosidl_typesupport_introspection_c) -lrosidl_typesupport_introspection_c -lrosidl_runtime_c -lrcutils
    # shellcheck disable=SC2046
    cxx_library -o "$out/lib/lib${package}__rosidl_typesupport_fastrtps_c.so" \
        $(sources "$gen/fastrtps_c" '*.cpp') "${link[@]}" -l"${package}__rosidl_generator_c" \
        $(deps rosidl_typesupport_fastrtps_c) $(deps rosidl_generator_c) \
        -lrosidl_typesupport_fastrtps_c -lrosidl_typesupport_fastrtps_cpp -lfastcdr -lrmw -lrosidl_runtime_c -lrcutils
    # shellcheck disable=SC2046
    cxx_library -o "$out/lib/lib${package}__rosidl_typesupport_c.so" $(sources "$gen/typesupport_c" '*.cpp') \
        "${link[@]}" -l"${package}__rosidl_generator_c" -lrosidl_typesupport_c -lrosidl_runtime_c -lrcpputils -lrcutils
    # shellcheck disable=SC2046
    c_library -I"$python_include" -I"$numpy_include" -o "$out/lib/lib${package}__rosidl_generator_py.so" \
        $(sources "$gen/py" '*_s.c') "${link[@]}" -l"${package}__rosidl_generator_c" -l"${package}__rosidl_typesupport_c" \
        $(deps rosidl_generator_py) -lrosidl_runtime_c -lrcutils

    # The Python package: its modules, and one extension per type support.
    mkdir -p "$out/python/$package"
    touch "$out/python/$package/__init__.py"
    for kind in msg srv; do [ -d "$gen/py/$kind" ] && cp -r "$gen/py/$kind" "$out/python/$package/"; done
    for support in rosidl_typesupport_c rosidl_typesupport_fastrtps_c rosidl_typesupport_introspection_c; do
        c_library -I"$python_include" -I"$numpy_include" -o "$out/python/$package/${package}_s__${support}.so" \
            "$gen/py/_${package}_s.ep.${support}.c" "${link[@]}" -l"${package}__rosidl_generator_py" \
            -l"${package}__rosidl_generator_c" -l"${package}__${support}" -lrosidl_typesupport_c \
            -lrosidl_runtime_c -lrmw -lrosidl_dynamic_typesupport -lrcutils
    done
done
