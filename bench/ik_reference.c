/* Scalar C reference for NVMP's batch inverse kinematics (bench/bench_core.py compiles and loads it).
 *
 * One pose at a time, the textbook way (paper eq. 3-7), with NVMP's conventions
 * (nvmp/core/kinematics.py):
 *   dofs  = roll, pitch, yaw (rad), heave, surge, sway (m), heave measured up from settled;
 *   Q     = Rz(yaw) Ry(pitch) Rx(roll);
 *   r     = (surge, sway, home_height + heave);
 *   leg i = |r + Q b_i - a_i|, a_i the base joints, b_i the platform joints (platform frame).
 *
 * Plain scalar C, no intrinsics, no OpenMP: what a C programmer would write first. bench_core.py
 * builds it with `cc -O2 -shared -fPIC` (and reports -O3 -march=native next to it) and checks its
 * results against nvmp's before timing it.
 */
#include <math.h>

static void one_pose(const double *d, const double *base, const double *plat, double home_height, double *out)
{
    const double cr = cos(d[0]), sr = sin(d[0]);
    const double cp = cos(d[1]), sp = sin(d[1]);
    const double cy = cos(d[2]), sy = sin(d[2]);
    const double q00 = cy * cp, q01 = cy * sp * sr - sy * cr, q02 = cy * sp * cr + sy * sr;
    const double q10 = sy * cp, q11 = sy * sp * sr + cy * cr, q12 = sy * sp * cr - cy * sr;
    const double q20 = -sp, q21 = cp * sr, q22 = cp * cr;
    const double rx = d[4], ry = d[5], rz = home_height + d[3];
    for (int i = 0; i < 6; i++) {
        const double *a = base + 3 * i, *b = plat + 3 * i;
        const double lx = rx + q00 * b[0] + q01 * b[1] + q02 * b[2] - a[0];
        const double ly = ry + q10 * b[0] + q11 * b[1] + q12 * b[2] - a[1];
        const double lz = rz + q20 * b[0] + q21 * b[1] + q22 * b[2] - a[2];
        out[i] = sqrt(lx * lx + ly * ly + lz * lz);
    }
}

/* Leg lengths of n poses: dofs (n, 6) and out (n, 6) C-contiguous, base and plat (6, 3). */
void ik_leg_lengths(const double *dofs, long n, const double *base, const double *plat, double home_height,
                    double *out)
{
    for (long k = 0; k < n; k++)
        one_pose(dofs + 6 * k, base, plat, home_height, out + 6 * k);
}
