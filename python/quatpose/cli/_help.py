"""The help texts of the commands (their epilogs) and the default picture names they quote."""

DEMO_FRAMES_PNG = "quatpose_demo_frames.png"
DEMO_METRICS_PNG = "quatpose_demo_metrics.png"
COMPARE_PNG = "quatpose_compare.png"


PAIR_FORMATS = """\
input formats (IN):
  .npz  q0, q1        (N, 4) quaternions (x, y, z, w); (w, x, y, z) with --scalar-first
        or frames0, frames1  (N, 3, 3): row k is the k-th axis vector of the frame in the
                      reference frame F's coordinates (frames0[i, 0] is G's x axis)
        p0, p1        (N, 3) positions, optional
        No other arrays; object (pickled) arrays are refused, never loaded.  Members saved
        with numpy.savez are memory-mapped, numpy.savez_compressed ones are decompressed as
        a stream; either way the input is processed in chunks of --chunk pairs.
  .csv  a header line naming the columns (any order, case-insensitive), one line per pair:
          q0_x,q0_y,q0_z,q0_w,q1_x,q1_y,q1_z,q1_w[,p0_x,p0_y,p0_z,p1_x,p1_y,p1_z]
        or frames: f0_<axis><component> and f1_<axis><component> for axis, component in
        x, y, z (f0_xy = y component of G's x axis = frames0[i, 0, 1]):
          f0_xx,f0_xy,f0_xz,f0_yx,f0_yy,f0_yz,f0_zx,f0_zy,f0_zz,f1_xx,...,f1_zz[,p0_x,...]
        Blank lines are skipped; a leading '#' on the header is ignored.  Columns are named,
        so --scalar-first does not change how a CSV is read (only how one is written).
"""


OUTPUT_FORMATS = """\
output formats (OUT, chosen by its extension; written to a temporary file in the same
folder and renamed when complete):
  .npz  t (M,) float64 (whatever --dtype)   q (N, M, 4)   p (N, M, 3) if positions were given
        R (N, M, 3, 3) rotation matrices with --matrices (columns = rotated axes;
        for frame-lerp: of the nearest rotations)
        Uncompressed.  Each chunk is computed once and its members are written to one
        temporary .npy per member next to OUT, copied into OUT at the end (the folder needs
        room for about OUT plus its largest member while that runs).
  .csv  one line per (pair, step):
          pair,step,t,q_x,q_y,q_z,q_w[,p_x,p_y,p_z][,R_00,R_01,...,R_22]
        (q_w,q_x,q_y,q_z with --scalar-first; R_ij = row i, column j), every number with
        the fewest digits that read back to the same value (t as float64, the rest in
        the output dtype).
"""


BEHAVIOUR = """\
exit status: 0 success, 2 bad usage or bad input (one line on stderr; --debug for a
traceback), 130 interrupted (no partial output is left), 1 internal error.
"""


INTERPOLATE_EPILOG = f"""\
methods: slerp (constant angular speed on the geodesic), nlerp (same path, not constant
speed), frame-lerp (convex combination of the frame vectors: not orthonormal in between;
q is that of the nearest rotation), euler-lerp (convex combination of Euler angles in
--seq, each the shorter way round: depends on the reference frame).

{PAIR_FORMATS}
{OUTPUT_FORMATS}
{BEHAVIOUR}
examples:
  quatpose interpolate poses.npz -o out.npz --steps 32 --matrices
  quatpose interpolate poses.csv -o out.csv --method nlerp --backend opencl --dtype float32
"""


TRAJECTORY_EPILOG = f"""\
keyframe format (KEYS, .npz):
  times   (K,) shared by all trajectories, or (B, K) one row per trajectory; strictly
          increasing, K >= 2
  q       (B, K, 4) or (K, 4) (one trajectory) keyframe quaternions (x, y, z, w), any signs
          (each keyframe is flipped to the previous one's hemisphere); (w, x, y, z) with
          --scalar-first.  Or frames (B, K, 3, 3) / (K, 3, 3), row k = k-th axis vector.
  p       (B, K, 3) or (K, 3) keyframe positions, optional
sample times: --times T [T ...] (shared by all trajectories), or --steps M: M evenly spaced
times from the first to the last keyframe time of each trajectory (then t is (B, M) when
times is (B, K)).  Samples outside a trajectory's keyframe times hold its end pose.

output (.npz): t (M,) or (B, M) float64, q (B, M, 4), p (B, M, 3) with positions, R (B, M, 3, 3) with
--matrices, omega (B, M, 3) with --angular-velocity (rad per unit time, world frame).
(.csv): trajectory,step,t,q_x,q_y,q_z,q_w[,p_x,p_y,p_z][,R_00..R_22][,omega_x,omega_y,omega_z]

{BEHAVIOUR}
examples:
  quatpose trajectory keys.npz -o path.npz --steps 200 --method squad --positions catmull-rom
  quatpose trajectory keys.npz -o path.csv --times 0 0.5 1 1.5 2 --angular-velocity
"""


DEMO_EPILOG = f"""\
Prints the lecture's example (G = F, H = -90 degrees about y) step by step, then times
1,000,000 random pose pairs x 32 steps on the default backend ("auto") and checks a sample
of 1000 pairs against the NumPy reference.  Writes {DEMO_FRAMES_PNG} (frames drawn as
axis triads for slerp, frame-lerp and euler-lerp) and {DEMO_METRICS_PNG} (quality metrics)
into the current folder or --out DIR (needs matplotlib: pip install 'quatpose[plot]');
pictures that exist are kept unless --force (checked before anything runs).
--small (or QUATPOSE_DEMO_SMALL=1 in the environment) uses 10,000 pairs.

examples:
  quatpose demo --small
  quatpose demo --small --out pictures --force
"""


COMPARE_EPILOG = f"""\
Interpolates the pairs of IN (same formats as 'quatpose interpolate'; at most --limit pairs)
or, without IN, embedded example pairs, with every method, and prints a table of quality
metrics: orthonormality error of the frames (max |F F^T - I|), angular-speed uniformity
(max/min angle between consecutive samples; 1 is perfect), deviation from the geodesic
(degrees) and dependence on the reference frame F (degrees; F rotated by a fixed rotation).
Writes the picture {COMPARE_PNG} (or --png PATH): the metrics as bars, and the
angular step per sample of one pair: pair 0 of IN, or the embedded general pair, pair 1
(pairs are numbered from 0, as in every message; a CSV pair also by its line).

examples:
  quatpose compare
  quatpose compare poses.npz --steps 32 --png cmp.png
"""


BENCH_EPILOG = """\
Writes NAME.json, NAME.md and NAME.png (and NAME-float64.png with both dtypes) into the
current folder, or into --out DIR; result files that exist are kept unless --force.  The
checkout's own script, bench/run_bench.py (bash run.sh bench), writes into bench/results/.

examples:
  quatpose bench --tiny
  quatpose bench --ops slerp --dtypes float32 --sizes 1e6,8e6 --out results/
"""


BACKENDS_EPILOG = """\
Lists the backends that run here with their default device, the ones that cannot run and
why, the devices found, and the versions of numpy, warp-lang, drjit and pyopencl.

example:
  quatpose backends
"""
