//! Rotation math for the motion space.
//!
//! Conventions, stated once for the whole crate:
//! - Rotations act on column vectors: `v' = R v`. Composition `a * b` applies `b` first.
//! - Angles are radians in code; degrees appear only at the edges (BVH channels, MPJRE reports).
//! - Axis-angle is a 3-vector `axis * angle`; outputs lie in the closed ball of radius pi.
//! - Quaternions are unit `(w, x, y, z)`, scalar first, and are kept with `w >= 0` on output of
//!   `from_matrix` only; `q` and `-q` are the same rotation everywhere else.
//! - Euler angles follow BVH: the channel order `Z X Y` means `R = Rz(a) * Rx(b) * Ry(c)`
//!   (intrinsic rotations about the listed axes, leftmost outermost).
//! - 6-D rotations are the first two columns of the matrix (Zhou et al. 2019), column-major.

use std::ops::Mul;

/// A 3-vector of f64.
pub type Vec3 = [f64; 3];
/// A row-major 3x3 matrix: `m[row][col]`.
pub type Mat3 = [[f64; 3]; 3];

/// Dot product.
pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
/// Cross product.
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
/// Euclidean norm.
pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}
/// `a + b`.
pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
/// `a - b`.
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
/// `s * a`.
pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
/// `a / |a|`, or `None` for a (near) zero vector.
pub fn normalized(a: Vec3) -> Option<Vec3> {
    let n = norm(a);
    (n > 1e-12).then(|| scale(a, 1.0 / n))
}
/// Any unit vector perpendicular to `a` (a need not be unit).
pub fn any_perpendicular(a: Vec3) -> Vec3 {
    let ax = [a[0].abs(), a[1].abs(), a[2].abs()];
    let other = if ax[0] <= ax[1] && ax[0] <= ax[2] {
        [1.0, 0.0, 0.0]
    } else if ax[1] <= ax[2] {
        [0.0, 1.0, 0.0]
    } else {
        [0.0, 0.0, 1.0]
    };
    normalized(cross(a, other)).unwrap_or([1.0, 0.0, 0.0])
}

/// `y.atan2(x)` for `y >= 0`, `x >= 0`, the quadrant of half rotation angles, at well under half the
/// cost: `atan(y / x)` when `x > 0` (the quotient rounds once, so this stays within an ulp of
/// `atan2`, and an overflow to infinity still gives pi/2), libm's `atan2` otherwise (zero, NaN).
fn atan2_first_quadrant(y: f64, x: f64) -> f64 {
    if x > 0.0 {
        (y / x).atan()
    } else {
        y.atan2(x)
    }
}

/// A unit quaternion `(w, x, y, z)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quat {
    pub w: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl std::ops::Neg for Quat {
    type Output = Quat;
    /// `-q`, the same rotation.
    fn neg(self) -> Quat {
        Quat { w: -self.w, x: -self.x, y: -self.y, z: -self.z }
    }
}

impl Mul for Quat {
    type Output = Quat;
    fn mul(self, b: Quat) -> Quat {
        let a = self;
        Quat {
            w: a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
            x: a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
            y: a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
            z: a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
        }
    }
}

impl Quat {
    /// The identity rotation.
    pub const IDENTITY: Quat = Quat { w: 1.0, x: 0.0, y: 0.0, z: 0.0 };

    /// Rotation of `angle` radians about the unit `axis`.
    pub fn from_axis_angle_parts(axis: Vec3, angle: f64) -> Quat {
        let (s, c) = (0.5 * angle).sin_cos();
        Quat { w: c, x: axis[0] * s, y: axis[1] * s, z: axis[2] * s }
    }

    /// Rotation from an axis-angle vector (any length; `|aa|` is the angle).
    pub fn from_axis_angle(aa: Vec3) -> Quat {
        let theta = norm(aa);
        // sin(theta/2)/theta by its Taylor series near 0 so tiny rotations keep full precision.
        let k = if theta < 1e-6 { 0.5 - theta * theta / 48.0 } else { (0.5 * theta).sin() / theta };
        Quat { w: (0.5 * theta).cos(), x: aa[0] * k, y: aa[1] * k, z: aa[2] * k }
    }

    /// Axis-angle vector in the ball of radius pi.
    pub fn to_axis_angle(self) -> Vec3 {
        // Pick the hemisphere w >= 0 so the angle is in [0, pi].
        let q = if self.w < 0.0 { -self } else { self };
        let v = [q.x, q.y, q.z];
        let s = norm(v);
        // atan2 is well conditioned both near 0 (s -> 0) and near pi (w -> 0), unlike acos(w).
        let k = if s < 1e-9 {
            2.0 / q.w.max(1e-300) * (1.0 + s * s / (3.0 * q.w * q.w))
        } else {
            2.0 * atan2_first_quadrant(s, q.w) / s
        };
        scale(v, k)
    }


    /// `self * r`, where `r` is the rotation about the coordinate `axis` with half-angle sine `s` and
    /// cosine `c`. The same value as the general product (only its terms that are exactly zero are
    /// left out, so at most the sign of a zero differs), at half the multiplications: composing
    /// Euler channels is the hot loop of BVH canonicalization.
    pub fn mul_axis(self, axis: Axis, s: f64, c: f64) -> Quat {
        let a = self;
        match axis {
            Axis::X => Quat { w: a.w * c - a.x * s, x: a.w * s + a.x * c, y: a.y * c + a.z * s, z: a.z * c - a.y * s },
            Axis::Y => Quat { w: a.w * c - a.y * s, x: a.x * c - a.z * s, y: a.w * s + a.y * c, z: a.x * s + a.z * c },
            Axis::Z => Quat { w: a.w * c - a.z * s, x: a.x * c + a.y * s, y: a.y * c - a.x * s, z: a.w * s + a.z * c },
        }
    }

    /// The inverse rotation (conjugate of a unit quaternion).
    pub fn conj(self) -> Quat {
        Quat { w: self.w, x: -self.x, y: -self.y, z: -self.z }
    }

    /// Four-component dot product.
    pub fn dot(self, b: Quat) -> f64 {
        self.w * b.w + self.x * b.x + self.y * b.y + self.z * b.z
    }

    /// Rescaled to unit norm (identity for a zero quaternion).
    pub fn normalize(self) -> Quat {
        let n = self.dot(self).sqrt();
        if n < 1e-300 {
            return Quat::IDENTITY;
        }
        Quat { w: self.w / n, x: self.x / n, y: self.y / n, z: self.z / n }
    }

    /// `R v`.
    pub fn rotate(self, v: Vec3) -> Vec3 {
        let u = [self.x, self.y, self.z];
        let t = scale(cross(u, v), 2.0);
        add(add(v, scale(t, self.w)), cross(u, t))
    }

    /// Rotation matrix.
    pub fn to_matrix(self) -> Mat3 {
        let Quat { w, x, y, z } = self;
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    }

    /// From a rotation matrix (Shepperd's method: the largest diagonal term picks the branch).
    pub fn from_matrix(m: Mat3) -> Quat {
        let tr = m[0][0] + m[1][1] + m[2][2];
        let q = if tr > m[0][0].max(m[1][1]).max(m[2][2]) {
            let s = (1.0 + tr).sqrt() * 2.0;
            Quat { w: 0.25 * s, x: (m[2][1] - m[1][2]) / s, y: (m[0][2] - m[2][0]) / s, z: (m[1][0] - m[0][1]) / s }
        } else if m[0][0] >= m[1][1] && m[0][0] >= m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            Quat { w: (m[2][1] - m[1][2]) / s, x: 0.25 * s, y: (m[0][1] + m[1][0]) / s, z: (m[0][2] + m[2][0]) / s }
        } else if m[1][1] >= m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            Quat { w: (m[0][2] - m[2][0]) / s, x: (m[0][1] + m[1][0]) / s, y: 0.25 * s, z: (m[1][2] + m[2][1]) / s }
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            Quat { w: (m[1][0] - m[0][1]) / s, x: (m[0][2] + m[2][0]) / s, y: (m[1][2] + m[2][1]) / s, z: 0.25 * s }
        };
        let q = q.normalize();
        if q.w < 0.0 {
            -q
        } else {
            q
        }
    }

    /// The 6-D representation: matrix columns 0 and 1, `[c0x, c0y, c0z, c1x, c1y, c1z]`.
    pub fn to_6d(self) -> [f64; 6] {
        let m = self.to_matrix();
        [m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1]]
    }

    /// From a 6-D representation by Gram-Schmidt (any two non-parallel columns).
    pub fn from_6d(r: [f64; 6]) -> Quat {
        let a = normalized([r[0], r[1], r[2]]).unwrap_or([1.0, 0.0, 0.0]);
        let b0 = [r[3], r[4], r[5]];
        let b = normalized(sub(b0, scale(a, dot(a, b0)))).unwrap_or_else(|| any_perpendicular(a));
        let c = cross(a, b);
        Quat::from_matrix([[a[0], b[0], c[0]], [a[1], b[1], c[1]], [a[2], b[2], c[2]]])
    }

    /// Geodesic angle of this rotation in [0, pi].
    pub fn angle(self) -> f64 {
        let v = norm([self.x, self.y, self.z]);
        2.0 * atan2_first_quadrant(v, self.w.abs())
    }

    /// Geodesic distance between two rotations in [0, pi] radians.
    pub fn angle_to(self, b: Quat) -> f64 {
        (self.conj() * b).angle()
    }

    /// Spherical interpolation along the shorter arc; `t = 0` gives `self`, `t = 1` gives `b`.
    pub fn slerp(self, b: Quat, t: f64) -> Quat {
        let mut b = b;
        let mut d = self.dot(b);
        if d < 0.0 {
            b = -b;
            d = -d;
        }
        if d > 0.9995 {
            // Nearly parallel: linear interpolation is exact to first order and avoids 0/0.
            let q = Quat {
                w: self.w + t * (b.w - self.w),
                x: self.x + t * (b.x - self.x),
                y: self.y + t * (b.y - self.y),
                z: self.z + t * (b.z - self.z),
            };
            return q.normalize();
        }
        let theta = d.min(1.0).acos();
        let s = theta.sin();
        let (ka, kb) = (((1.0 - t) * theta).sin() / s, (t * theta).sin() / s);
        Quat {
            w: ka * self.w + kb * b.w,
            x: ka * self.x + kb * b.x,
            y: ka * self.y + kb * b.y,
            z: ka * self.z + kb * b.z,
        }
        .normalize()
    }

    /// The smallest rotation taking direction `a` to direction `b` (need not be unit).
    /// For opposite directions the axis is any perpendicular of `a`.
    pub fn from_two_vectors(a: Vec3, b: Vec3) -> Quat {
        let (Some(a), Some(b)) = (normalized(a), normalized(b)) else { return Quat::IDENTITY };
        let d = dot(a, b);
        if d < -1.0 + 1e-12 {
            return Quat::from_axis_angle_parts(any_perpendicular(a), std::f64::consts::PI);
        }
        let c = cross(a, b);
        Quat { w: 1.0 + d, x: c[0], y: c[1], z: c[2] }.normalize()
    }

    /// The rotation taking the frame (`primary`, `secondary`) onto (`primary_to`, `secondary_to`):
    /// primaries are matched exactly, secondaries as closely as the primaries allow.
    /// Falls back to [`Quat::from_two_vectors`] when a secondary is parallel to its primary.
    pub fn from_frames(primary: Vec3, secondary: Vec3, primary_to: Vec3, secondary_to: Vec3) -> Quat {
        let basis = |p: Vec3, s: Vec3| -> Option<Mat3> {
            let e0 = normalized(p)?;
            let e1 = normalized(sub(s, scale(e0, dot(e0, s))))?;
            if norm(sub(s, scale(e0, dot(e0, s)))) < 1e-6 * norm(s) {
                return None;
            }
            let e2 = cross(e0, e1);
            Some([[e0[0], e1[0], e2[0]], [e0[1], e1[1], e2[1]], [e0[2], e1[2], e2[2]]])
        };
        match (basis(primary, secondary), basis(primary_to, secondary_to)) {
            (Some(from), Some(to)) => Quat::from_matrix(mat_mul(to, transpose(from))),
            _ => Quat::from_two_vectors(primary, primary_to),
        }
    }

    /// From Euler angles (radians) applied as `R = R(order[0], a0) * R(order[1], a1) * R(order[2], a2)`.
    pub fn from_euler(order: EulerOrder, angles: Vec3) -> Quat {
        let r = |axis: Axis, a: f64| Quat::from_axis_angle_parts(axis.unit(), a);
        r(order.0[0], angles[0]) * r(order.0[1], angles[1]) * r(order.0[2], angles[2])
    }

    /// Euler angles (radians) for `order`, inverse of [`Quat::from_euler`]. For Tait-Bryan orders
    /// the middle angle lies in [-pi/2, pi/2]; for proper Euler orders in [0, pi]. At gimbal lock the
    /// first angle carries the whole rotation about the locked axis and the third is 0.
    pub fn to_euler(self, order: EulerOrder) -> Vec3 {
        order.decompose(self.to_matrix())
    }
}

/// `a * b`.
pub fn mat_mul(a: Mat3, b: Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    m
}
/// Transpose.
pub fn transpose(a: Mat3) -> Mat3 {
    [[a[0][0], a[1][0], a[2][0]], [a[0][1], a[1][1], a[2][1]], [a[0][2], a[1][2], a[2][2]]]
}

/// A coordinate axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    /// Index 0, 1 or 2.
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
    /// The unit vector.
    pub fn unit(self) -> Vec3 {
        let mut v = [0.0; 3];
        v[self.index()] = 1.0;
        v
    }
    /// Parse `X`, `Y` or `Z` (either case).
    pub fn parse(c: char) -> Option<Axis> {
        match c.to_ascii_uppercase() {
            'X' => Some(Axis::X),
            'Y' => Some(Axis::Y),
            'Z' => Some(Axis::Z),
            _ => None,
        }
    }
}

/// An Euler order of three axes, consecutive axes distinct (all 12 Tait-Bryan and proper orders).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct EulerOrder(pub [Axis; 3]);

impl EulerOrder {
    /// Build an order; `None` if two consecutive axes are equal.
    pub fn new(axes: [Axis; 3]) -> Option<EulerOrder> {
        (axes[0] != axes[1] && axes[1] != axes[2]).then_some(EulerOrder(axes))
    }

    /// All 12 valid orders.
    pub fn all() -> Vec<EulerOrder> {
        let ax = [Axis::X, Axis::Y, Axis::Z];
        let mut v = Vec::new();
        for a in ax {
            for b in ax {
                for c in ax {
                    if let Some(o) = EulerOrder::new([a, b, c]) {
                        v.push(o);
                    }
                }
            }
        }
        v
    }

    fn decompose(self, m: Mat3) -> Vec3 {
        let [a0, a1, a2] = self.0;
        let (i, j) = (a0.index(), a1.index());
        if a0 != a2 {
            // Tait-Bryan. k is the third axis, `sign` the parity of (i, j, k).
            let k = a2.index();
            let sign = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
            // atan2 of sine and cosine keeps full precision near +/-pi/2, where asin loses half the digits.
            let cos_b = m[i][i].hypot(m[i][j]);
            let b = (sign * m[i][k]).atan2(cos_b);
            if cos_b > 1e-9 {
                let a = (-sign * m[j][k]).atan2(m[k][k]);
                let c = (-sign * m[i][j]).atan2(m[i][i]);
                [a, b, c]
            } else {
                [lock_first_angle(m, a0, a1, b), b, 0.0]
            }
        } else {
            // Proper Euler (i, j, i); k is the remaining axis.
            let k = 3 - i - j;
            let sign = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
            let sin_b = m[i][j].hypot(m[i][k]);
            let b = sin_b.atan2(m[i][i]);
            if sin_b > 1e-9 {
                let a = m[j][i].atan2(-sign * m[k][i]);
                let c = m[i][j].atan2(sign * m[i][k]);
                [a, b, c]
            } else {
                [lock_first_angle(m, a0, a1, b), b, 0.0]
            }
        }
    }
}

/// At gimbal lock the third angle is set to 0, so `m * R(a1, -b)` is a pure rotation about `a0`.
fn lock_first_angle(m: Mat3, a0: Axis, a1: Axis, b: f64) -> f64 {
    let r = mat_mul(m, Quat::from_axis_angle_parts(a1.unit(), -b).to_matrix());
    let (i1, i2) = ((a0.index() + 1) % 3, (a0.index() + 2) % 3);
    r[i2][i1].atan2(r[i1][i1])
}

impl std::fmt::Display for EulerOrder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for a in self.0 {
            write!(f, "{:?}", a)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn close(a: Quat, b: Quat, tol: f64) -> bool {
        a.angle_to(b) < tol
    }

    fn arb_quat() -> impl Strategy<Value = Quat> {
        (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
            .prop_filter("nonzero", |(w, x, y, z)| w * w + x * x + y * y + z * z > 1e-3)
            .prop_map(|(w, x, y, z)| Quat { w, x, y, z }.normalize())
    }

    #[test]
    fn golden_rotations() {
        // 90 degrees about Z takes X to Y.
        let q = Quat::from_axis_angle([0.0, 0.0, PI / 2.0]);
        let v = q.rotate([1.0, 0.0, 0.0]);
        assert!((v[0]).abs() < 1e-12 && (v[1] - 1.0).abs() < 1e-12);
        // BVH "Zrotation Xrotation Yrotation" = Rz * Rx * Ry: check against explicit matrices.
        let (a, b, c) = (0.3f64, -0.7f64, 1.1f64);
        let rz = [[a.cos(), -a.sin(), 0.0], [a.sin(), a.cos(), 0.0], [0.0, 0.0, 1.0]];
        let rx = [[1.0, 0.0, 0.0], [0.0, b.cos(), -b.sin()], [0.0, b.sin(), b.cos()]];
        let ry = [[c.cos(), 0.0, c.sin()], [0.0, 1.0, 0.0], [-c.sin(), 0.0, c.cos()]];
        let m = mat_mul(mat_mul(rz, rx), ry);
        let q = Quat::from_euler(EulerOrder([Axis::Z, Axis::X, Axis::Y]), [a, b, c]);
        let qm = q.to_matrix();
        for i in 0..3 {
            for j in 0..3 {
                assert!((m[i][j] - qm[i][j]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn axis_angle_edge_cases() {
        assert_eq!(Quat::IDENTITY.to_axis_angle(), [0.0, 0.0, 0.0]);
        let tiny = [1e-10, -2e-10, 3e-10];
        let back = Quat::from_axis_angle(tiny).to_axis_angle();
        for k in 0..3 {
            assert!((back[k] - tiny[k]).abs() < 1e-20);
        }
        // Exactly pi and just past pi: output stays in the pi-ball and is the same rotation.
        for angle in [PI, PI + 1e-9, PI - 1e-9, 2.0 * PI - 0.1, 3.0 * PI] {
            let aa = scale([0.0, 0.6, 0.8], angle);
            let q = Quat::from_axis_angle(aa);
            let out = q.to_axis_angle();
            assert!(norm(out) <= PI + 1e-12, "angle {angle}: |out| = {}", norm(out));
            assert!(close(Quat::from_axis_angle(out), q, 1e-9));
        }
    }

    #[test]
    fn euler_gimbal_lock() {
        for order in EulerOrder::all() {
            let mid = if order.0[0] == order.0[2] { 0.0 } else { PI / 2.0 };
            let q = Quat::from_euler(order, [0.4, mid, 0.3]);
            let e = q.to_euler(order);
            assert!(close(Quat::from_euler(order, e), q, 1e-9), "{order}");
        }
    }

    #[test]
    fn two_vectors_opposite() {
        let q = Quat::from_two_vectors([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]);
        let v = q.rotate([1.0, 0.0, 0.0]);
        assert!((v[0] + 1.0).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn axis_angle_round_trip(q in arb_quat()) {
            let aa = q.to_axis_angle();
            prop_assert!(norm(aa) <= PI + 1e-12);
            prop_assert!(close(Quat::from_axis_angle(aa), q, 1e-10));
        }

        #[test]
        fn axis_angle_near_pi(axis in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0), eps in -1e-6f64..1e-6) {
            let Some(ax) = normalized([axis.0, axis.1, axis.2]) else { return Ok(()) };
            let q = Quat::from_axis_angle(scale(ax, PI + eps));
            let aa = q.to_axis_angle();
            prop_assert!(norm(aa) <= PI + 1e-12);
            prop_assert!(close(Quat::from_axis_angle(aa), q, 1e-9));
        }

        #[test]
        fn matrix_round_trip(q in arb_quat()) {
            prop_assert!(close(Quat::from_matrix(q.to_matrix()), q, 1e-10));
        }

        #[test]
        fn six_d_round_trip(q in arb_quat()) {
            prop_assert!(close(Quat::from_6d(q.to_6d()), q, 1e-10));
        }

        #[test]
        fn euler_round_trip_all_orders(q in arb_quat()) {
            for order in EulerOrder::all() {
                let e = q.to_euler(order);
                prop_assert!(close(Quat::from_euler(order, e), q, 1e-8), "order {}", order);
            }
        }

        #[test]
        fn slerp_endpoints_and_midpoint(a in arb_quat(), b in arb_quat()) {
            prop_assert!(close(a.slerp(b, 0.0), a, 1e-9));
            prop_assert!(close(a.slerp(b, 1.0), b, 1e-9));
            let m = a.slerp(b, 0.5);
            let d = a.angle_to(b);
            prop_assert!((a.angle_to(m) - d / 2.0).abs() < 1e-7);
            prop_assert!((m.angle_to(b) - d / 2.0).abs() < 1e-7);
        }

        #[test]
        fn geodesic_is_a_metric(a in arb_quat(), b in arb_quat(), c in arb_quat()) {
            prop_assert!((a.angle_to(b) - b.angle_to(a)).abs() < 1e-9);
            prop_assert!(a.angle_to(c) <= a.angle_to(b) + b.angle_to(c) + 1e-9);
            prop_assert!(a.angle_to(b) <= PI + 1e-12);
            // Left-invariance: the angle does not depend on the world frame.
            prop_assert!(((c * a).angle_to(c * b) - a.angle_to(b)).abs() < 1e-9);
        }

        #[test]
        fn frames_align(a in arb_quat(), p in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0), s in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)) {
            let (p, s) = ([p.0, p.1, p.2], [s.0, s.1, s.2]);
            prop_assume!(norm(cross(p, s)) > 1e-3);
            let q = Quat::from_frames(p, s, a.rotate(p), a.rotate(s));
            prop_assert!(close(q, a, 1e-8));
        }

        #[test]
        fn mul_axis_is_the_general_product(a in arb_quat(), angle in -7.0f64..7.0) {
            let (s, c) = (0.5 * angle).sin_cos();
            for axis in [Axis::X, Axis::Y, Axis::Z] {
                let fast = a.mul_axis(axis, s, c);
                let general = a * Quat::from_axis_angle_parts(axis.unit(), angle);
                // Bit for bit: `==` on f64 also equates the two signs of zero, the only allowed difference.
                prop_assert!(fast == general, "{axis:?}: {fast:?} != {general:?}");
            }
        }
    }
}
