# Builds .ipopt/ for benchmarks/gpu/solve.sh (run on this project's Debian 12 machine, from the
# repository root): a Python 3.12 wheel of cyipopt 1.7.0 built against Debian's IPOPT 3.11.9,
# and lib.tar.xz with the shared libraries it loads that a bare GPU machine lacks (IPOPT,
# sequential MUMPS, SCOTCH, serial OpenBLAS as libblas / liblapack, gfortran, quadmath);
# about 10 MB. Needs: apt-get install coinor-libipopt-dev libopenblas0-serial pkg-config, and
# a Python 3.12 (PY312, default pyenv's 3.12.1).
set -euo pipefail
PY312=${PY312:-$HOME/.pyenv/versions/3.12.1/bin/python3.12}
W=$(mktemp -d)
"$PY312" -m venv "$W/v"
"$W/v/bin/pip" install -q numpy setuptools wheel cython
"$W/v/bin/pip" wheel -q --no-deps --no-build-isolation -w "$W/whl" cyipopt==1.7.0
(cd "$W" && mkdir x && cd x && python3 -m zipfile -e ../whl/*.whl .)
so=$(find "$W/x" -name "ipopt_wrapper*.so")
mkdir -p "$W/lib"
for n in libipopt.so.1 liblapack.so.3 libblas.so.3 libdmumps_seq-5.5.so libmumps_common_seq-5.5.so \
  libgfortran.so.5 libquadmath.so.0 libesmumps-7.0.so libscotch-7.0.so libscotcherr-7.0.so; do
  p=$(ldd "$so" | awk -v n="$n" '$1 == n {print $3}')
  [ -n "$p" ] || { echo "ipopt_pack: $n not found by ldd $so" >&2; exit 1; }
  cp -L "$p" "$W/lib/$n"
done
case "$(readlink -f /lib/x86_64-linux-gnu/libblas.so.3)" in
  *openblas*) cp -L /lib/x86_64-linux-gnu/libopenblas.so.0 "$W/lib/" ;;
  *) echo "ipopt_pack: libblas.so.3 is not OpenBLAS (apt-get install libopenblas0-serial)" >&2; exit 1 ;;
esac
rm -rf .ipopt && mkdir .ipopt
tar cJf .ipopt/lib.tar.xz -C "$W" lib
cp "$W"/whl/*.whl .ipopt/
rm -rf "$W"
du -sh .ipopt
