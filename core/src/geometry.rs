//! A small 2-D vector for the global inertial frame (SPEC §1), and angle helpers.
//!
//! Angles are radians from +x, counter-clockwise, everywhere inside the code.

use std::cell::Cell;
use std::ops::{Add, AddAssign, Mul, Neg, Sub};

/// Slots of [`heading_sin_cos`]'s memo (a power of two): [`HEADING_MEMO_WAYS`] in each of
/// its sets.
pub const HEADING_MEMO_SLOTS: usize = 16;

/// Slots of each set of [`heading_sin_cos`]'s memo.
pub const HEADING_MEMO_WAYS: usize = 2;

/// Sets of [`heading_sin_cos`]'s memo.
const HEADING_MEMO_SETS: usize = HEADING_MEMO_SLOTS / HEADING_MEMO_WAYS;

/// A memo slot: an angle's bits and that angle's `sin_cos`.
type MemoSlot = (u64, f64, f64);

thread_local! {
    /// [`heading_sin_cos`]'s memo: each slot holds an angle's bits and that angle's
    /// `sin_cos`, always a true pair (the initial one is +0.0's, (0.0, 1.0), exactly what
    /// `0.0f64.sin_cos()` returns); the newest of a set first.
    static HEADING_MEMO: [Cell<[MemoSlot; HEADING_MEMO_WAYS]>; HEADING_MEMO_SETS] =
        const { [const { Cell::new([(0, 0.0, 1.0); HEADING_MEMO_WAYS]) }; HEADING_MEMO_SETS] };
}

/// `heading_rad.sin_cos()`, bit for bit, through a small per-thread memo keyed by the
/// angle's bits ([`HEADING_MEMO_SLOTS`] slots, two-way set-associative).
///
/// Why: one tick of an engagement takes the sine and cosine of the same heading bits in
/// several places — the agent's and the target's RK4 ([`crate::integrate::HeadingStages`]),
/// fusion's v_X and guidance tangents, and the referee's velocities
/// ([`crate::kinematics::unicycle_velocity`]) — each about 25 ns of libm. `sin_cos` is a
/// pure function of its argument's bits, so a slot that holds these bits holds the value
/// the call would return: the same bits, whichever caller filled it; a miss (the angle in
/// neither slot of its set) computes it, stores it first in the set and moves the set's
/// first slot to its second (the second's angle is dropped). For headings only: many
/// distinct angles (lidar beams) would only evict each other.
///
/// Why two ways (issue 12, seventh round): a tick asks for the n + 1 headings of that tick
/// (the agents' and the target's), each several times in turn (fusion, the agents' RK4,
/// the target's, the referee), and two headings that share a slot of a direct-mapped memo
/// evict each other at every ask. With n = 4 in 16 direct-mapped slots that happened in
/// half of the ticks (1 − 15·14·13·12 / 16⁴), each time about five `sin_cos` calls more
/// (the thesis-lidar profile: a third of the memo's calls). In 8 sets of 2 a set must
/// receive three of the five headings for that, in 13 % of the ticks.
#[inline]
pub fn heading_sin_cos(heading_rad: f64) -> (f64, f64) {
    let bits = heading_rad.to_bits();
    // The set: the top bits of a multiplicative hash of the angle's bits.
    let set =
        (bits.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> (64 - HEADING_MEMO_SETS.trailing_zeros())) as usize;
    HEADING_MEMO.with(|memo| {
        let cell = &memo[set];
        let [first, second] = cell.get();
        if first.0 == bits {
            (first.1, first.2)
        } else if second.0 == bits {
            (second.1, second.2)
        } else {
            let (s, c) = heading_rad.sin_cos();
            cell.set([(bits, s, c), first]);
            (s, c)
        }
    })
}

/// A vector in the global frame, metres (positions), m/s (velocities) or m/s² (accelerations).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Vec2 {
    /// x component.
    pub x: f64,
    /// y component.
    pub y: f64,
}

impl Vec2 {
    /// The zero vector.
    pub const ZERO: Vec2 = Vec2 { x: 0.0, y: 0.0 };

    /// A vector from its components.
    pub const fn new(x: f64, y: f64) -> Self {
        Vec2 { x, y }
    }

    /// The unit vector at `angle_rad` from +x: (cos, sin).
    pub fn from_angle(angle_rad: f64) -> Self {
        let (s, c) = angle_rad.sin_cos();
        Vec2 { x: c, y: s }
    }

    /// (y, x): the (sin, cos) of a unit vector made by [`Vec2::from_angle`].
    #[cfg(test)]
    fn into_sin_cos(self) -> (f64, f64) {
        (self.y, self.x)
    }

    /// [`Vec2::from_angle`] of a heading, through [`heading_sin_cos`]'s memo (the same
    /// bits).
    #[inline]
    pub fn from_heading(heading_rad: f64) -> Self {
        let (s, c) = heading_sin_cos(heading_rad);
        Vec2 { x: c, y: s }
    }

    /// Dot product.
    pub fn dot(self, o: Vec2) -> f64 {
        self.x * o.x + self.y * o.y
    }

    /// z component of the cross product (self × o).
    pub fn cross(self, o: Vec2) -> f64 {
        self.x * o.y - self.y * o.x
    }

    /// Euclidean length, √(x² + y²).
    ///
    /// The plain square root of [`Vec2::norm_sq`], not `f64::hypot`: libm's `hypot` guards
    /// against overflow and underflow of x² + y² at a cost of 10–20 ns a call, and lasso's
    /// lengths (metres, m/s, m/s²) are nowhere near 1e±150. It was a fifth of an
    /// engagement's time (issue 12). Within about one ulp of `hypot`.
    pub fn norm(self) -> f64 {
        self.norm_sq().sqrt()
    }

    /// Squared length.
    pub fn norm_sq(self) -> f64 {
        self.dot(self)
    }

    /// Direction angle (atan2), radians in (−π, π].
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }

    /// Both components finite.
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }

    /// The array form used on the wire and in scenario files.
    pub fn to_array(self) -> [f64; 2] {
        [self.x, self.y]
    }
}

impl From<[f64; 2]> for Vec2 {
    fn from(a: [f64; 2]) -> Self {
        Vec2::new(a[0], a[1])
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
}

impl AddAssign for Vec2 {
    fn add_assign(&mut self, o: Vec2) {
        self.x += o.x;
        self.y += o.y;
    }
}

impl Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
}

impl Neg for Vec2 {
    type Output = Vec2;
    fn neg(self) -> Vec2 {
        Vec2::new(-self.x, -self.y)
    }
}

impl Mul<f64> for Vec2 {
    type Output = Vec2;
    fn mul(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
}

impl Mul<Vec2> for f64 {
    type Output = Vec2;
    fn mul(self, v: Vec2) -> Vec2 {
        v * self
    }
}

/// Wraps an angle to (−π, π].
///
/// An angle already in (−π, π] is returned as it is (exactly, and without the `fmod` that
/// `rem_euclid` calls: most callers pass angles that are already wrapped).
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    if a > -PI && a <= PI {
        return a;
    }
    let mut w = a.rem_euclid(TAU);
    if w > PI {
        w -= TAU;
    }
    w
}

/// True when `p` lies strictly inside the simple polygon `poly` (vertices in order; the
/// closing edge from last to first is implied). Even–odd rule.
pub fn point_in_polygon(p: Vec2, poly: &[Vec2]) -> bool {
    let n = poly.len();
    if n < 3 {
        return false;
    }
    let mut inside = false;
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a.y > p.y) != (b.y > p.y) {
            let x_cross = a.x + (p.y - a.y) * (b.x - a.x) / (b.y - a.y);
            if p.x < x_cross {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn the_heading_memo_returns_the_bits_of_sin_cos_on_hits_misses_and_special_values() {
        let bits = |(s, c): (f64, f64)| (s.to_bits(), c.to_bits());
        // Headings that drift by a few ulp to a few mrad a tick, many sharing a slot, each
        // asked several times (hits) and after others (misses), then special values.
        let mut angles: Vec<f64> = (0..4000).map(|k| -7.0 + 0.0035 * f64::from(k)).collect();
        angles.extend((0..64).map(|k| f64::from_bits(1.2f64.to_bits() + k)));
        angles.extend([0.0, -0.0, PI, -PI, 1e-310, f64::MAX, f64::INFINITY, f64::NEG_INFINITY, f64::NAN]);
        for (k, &a) in angles.iter().enumerate() {
            for &b in [a, angles[k / 2], a, angles[(k * 7) % angles.len()], a].iter() {
                let want = b.sin_cos();
                let got = heading_sin_cos(b);
                // NaN in, NaN out (sin_cos's NaN); otherwise the very bits.
                if b.is_nan() || !b.is_finite() {
                    assert!(got.0.is_nan() && got.1.is_nan(), "{b}: {got:?}");
                } else {
                    assert_eq!(bits(got), bits(want), "{b}");
                }
            }
        }
        assert_eq!(bits(Vec2::from_heading(0.7).into_sin_cos()), bits(0.7f64.sin_cos()));
    }

    #[test]
    fn two_headings_of_one_set_both_stay_in_the_memo_and_a_third_drops_the_older() {
        let set_of = |a: f64| {
            (a.to_bits().wrapping_mul(0x9E37_79B9_7F4A_7C15) >> (64 - HEADING_MEMO_SETS.trailing_zeros()))
                as usize
        };
        // Three headings that share a set.
        let mut same = (0..10_000).map(|k| 0.3 + 1e-3 * f64::from(k)).filter(|&a| set_of(a) == set_of(0.3));
        let (a, b, c) = (same.next().unwrap(), same.next().unwrap(), same.next().unwrap());
        let held = |set: usize| HEADING_MEMO.with(|m| m[set].get().map(|slot| slot.0));
        let bits = |(s, c): (f64, f64)| (s.to_bits(), c.to_bits());
        for &x in &[a, b, a, b, a] {
            assert_eq!(bits(heading_sin_cos(x)), bits(x.sin_cos()));
        }
        // a and b alternately: both held (a direct-mapped slot would hold the last only).
        let mut now = held(set_of(a));
        now.sort_unstable();
        let mut want = [a.to_bits(), b.to_bits()];
        want.sort_unstable();
        assert_eq!(now, want);
        // A third: it goes first, the newer of the two second, the older is dropped.
        assert_eq!(bits(heading_sin_cos(c)), bits(c.sin_cos()));
        assert_eq!(held(set_of(a)), [c.to_bits(), b.to_bits()]);
    }

    #[test]
    fn wrap_angle_maps_into_half_open_interval() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.5) - 0.5).abs() < 1e-15);
        assert!((wrap_angle(-0.5 - 4.0 * PI) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn point_in_polygon_distinguishes_inside_and_outside_of_a_square() {
        let sq = [Vec2::new(0.0, 0.0), Vec2::new(2.0, 0.0), Vec2::new(2.0, 2.0), Vec2::new(0.0, 2.0)];
        assert!(point_in_polygon(Vec2::new(1.0, 1.0), &sq));
        assert!(!point_in_polygon(Vec2::new(3.0, 1.0), &sq));
        assert!(!point_in_polygon(Vec2::new(1.0, -0.1), &sq));
    }
}
