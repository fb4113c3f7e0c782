#!/bin/bash
# Record what the must-show runs produce, for a bit-for-bit comparison of two commits.
# usage: behaviour.sh CHECKOUT OUT   (runs the CHECKOUT's code via PYTHONPATH)
set -u
HERE=$(cd "$(dirname "$0")" && pwd)
SRC=$(realpath $1); OUT=$(realpath -m $2)
mkdir -p $OUT; cd $SRC; export PYTHONPATH=$SRC
run() { name=$1; shift; /usr/bin/time -f "$name %e s" nice rh5opt "$@" > $OUT/$name.log 2>&1; echo "$name rc=$?" >> $OUT/rc.txt; }
run W2 solve W2 --no-hard-constraints --quiet --out $OUT/W2
run W2hard solve W2 --hard-constraints --quiet --out $OUT/W2hard
run J2 solve J2 --quiet --out $OUT/J2
run J3 solve J3 --quiet --out $OUT/J3
run export export-c W2 --no-hard-constraints --out $OUT/W2c
(cd $OUT/W2c && make -s > $OUT/make.log 2>&1 && ./solve > $OUT/W2c.out 2>&1; echo "W2c rc=$?" >> $OUT/rc.txt)
run mpc mpc W2 --delay 0.004 --plan $OUT/W2 --no-figures --quiet --out $OUT/W2mpc
python "$HERE/behaviour_digest.py" $OUT > $OUT/digest.txt
