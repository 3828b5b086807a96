#!/bin/sh
# The test build's linker for native code: the C compiler driver, linking
# with Debian's mold. A linker setting (use_test_build in scripts/lib.sh),
# not a rustflag, so that proc macros keep the same build in every
# invocation of the test command (lib.sh says why).
exec cc "$@" -fuse-ld=mold
