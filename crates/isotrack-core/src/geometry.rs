//! 2D polygons (metres): containment, closest boundary point and area, used for fluid
//! shapes, obstacles and the safety projection of particles out of solids.

/// A simple polygon; vertices in order (either orientation), not repeated at the end.
#[derive(Clone, Debug, PartialEq)]
pub struct Polygon {
    pub vertices: Vec<[f64; 2]>,
    lo: [f64; 2],
    hi: [f64; 2],
}

impl Polygon {
    pub fn new(vertices: Vec<[f64; 2]>) -> Self {
        let (lo, hi) = crate::neighbors::bounds(&vertices);
        Polygon { vertices, lo, hi }
    }

    pub fn rect(lo: [f64; 2], hi: [f64; 2]) -> Self {
        Polygon::new(vec![lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]])
    }

    pub fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        (self.lo, self.hi)
    }

    /// Even–odd containment test.
    pub fn contains(&self, p: [f64; 2]) -> bool {
        if p[0] < self.lo[0] || p[0] > self.hi[0] || p[1] < self.lo[1] || p[1] > self.hi[1] {
            return false;
        }
        let v = &self.vertices;
        let mut inside = false;
        let mut j = v.len() - 1;
        for i in 0..v.len() {
            let (a, b) = (v[i], v[j]);
            if (a[1] > p[1]) != (b[1] > p[1]) {
                let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
                if p[0] < x {
                    inside = !inside;
                }
            }
            j = i;
        }
        inside
    }

    /// Closest point on the polygon's boundary and its distance.
    pub fn closest_boundary_point(&self, p: [f64; 2]) -> ([f64; 2], f64) {
        self.closest_boundary_point_except(p, |_, _| false)
    }

    /// [`Polygon::closest_boundary_point`] over the edges `a → b` for which `skip(a, b)` is
    /// false (all of them if that leaves none).
    pub fn closest_boundary_point_except(
        &self,
        p: [f64; 2],
        skip: impl Fn([f64; 2], [f64; 2]) -> bool,
    ) -> ([f64; 2], f64) {
        let v = &self.vertices;
        let n = v.len();
        let keep_all = (0..n).all(|i| skip(v[i], v[(i + 1) % n]));
        let mut best = (v[0], f64::INFINITY);
        for i in 0..n {
            let a = v[i];
            let b = v[(i + 1) % n];
            if !keep_all && skip(a, b) {
                continue;
            }
            let ab = [b[0] - a[0], b[1] - a[1]];
            let len2 = ab[0] * ab[0] + ab[1] * ab[1];
            let t = if len2 > 0.0 {
                (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let q = [a[0] + t * ab[0], a[1] + t * ab[1]];
            let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
            if d < best.1 {
                best = (q, d);
            }
        }
        best
    }

    /// Signed area (positive for counter-clockwise vertices), m².
    pub fn signed_area(&self) -> f64 {
        let v = &self.vertices;
        let mut s = 0.0;
        for i in 0..v.len() {
            let a = v[i];
            let b = v[(i + 1) % v.len()];
            s += a[0] * b[1] - b[0] * a[1];
        }
        0.5 * s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_containment_distance_and_area() {
        let sq = Polygon::rect([0.0, 0.0], [1.0, 1.0]);
        assert!(sq.contains([0.5, 0.5]));
        assert!(!sq.contains([1.5, 0.5]));
        let (q, d) = sq.closest_boundary_point([0.5, 0.9]);
        assert!((d - 0.1).abs() < 1e-12 && (q[1] - 1.0).abs() < 1e-12);
        assert!((sq.signed_area() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn concave_polygon_containment() {
        // An L shape.
        let l = Polygon::new(vec![
            [0.0, 0.0],
            [2.0, 0.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 2.0],
            [0.0, 2.0],
        ]);
        assert!(l.contains([0.5, 1.5]));
        assert!(!l.contains([1.5, 1.5]));
        assert!((l.signed_area() - 3.0).abs() < 1e-12);
    }
}
