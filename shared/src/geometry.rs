//! Planar geometry for obstacles: distances between convex shapes and ray casts, in metres.
//!
//! A robot among obstacles needs two numbers every control step, and both backends must compute them the same
//! way: how far its footprint is from every obstacle (the collision test) and how far each beam of its range scan
//! travels (the observation). The footprint and the obstacles are convex: circles, ellipses and oriented boxes.
//! Distances between polygons are exact; an ellipse enters a distance as the polygon that circumscribes it
//! ([`ellipse_polygon`], within a few millimetres and never inside it, so a clearance is never overstated), and
//! enters a ray cast exactly.

/// A point or a vector of the plane.
pub type Point = [f64; 2];

fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1]]
}

fn dot(a: Point, b: Point) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

fn cross(a: Point, b: Point) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn norm(a: Point) -> f64 {
    a[0].hypot(a[1])
}

/// `p` turned by `yaw` about the origin, then moved by `by`.
pub fn transform(p: Point, yaw: f64, by: Point) -> Point {
    let (s, c) = yaw.sin_cos();
    [c * p[0] - s * p[1] + by[0], s * p[0] + c * p[1] + by[1]]
}

/// Distance from `p` to the segment `a`-`b`.
pub fn point_segment_distance(p: Point, a: Point, b: Point) -> f64 {
    let ab = sub(b, a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 { (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    norm(sub(p, [a[0] + t * ab[0], a[1] + t * ab[1]]))
}

/// Whether the segments `a0`-`a1` and `b0`-`b1` cross or touch.
fn segments_intersect(a0: Point, a1: Point, b0: Point, b1: Point) -> bool {
    let d1 = cross(sub(a1, a0), sub(b0, a0));
    let d2 = cross(sub(a1, a0), sub(b1, a0));
    let d3 = cross(sub(b1, b0), sub(a0, b0));
    let d4 = cross(sub(b1, b0), sub(a1, b0));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0)) && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0)) {
        return true;
    }
    // Collinear or touching cases: an end on the other segment.
    point_segment_distance(b0, a0, a1) == 0.0
        || point_segment_distance(b1, a0, a1) == 0.0
        || point_segment_distance(a0, b0, b1) == 0.0
        || point_segment_distance(a1, b0, b1) == 0.0
}

/// Distance between two segments (0 when they cross).
pub fn segment_segment_distance(a0: Point, a1: Point, b0: Point, b1: Point) -> f64 {
    if segments_intersect(a0, a1, b0, b1) {
        return 0.0;
    }
    point_segment_distance(a0, b0, b1)
        .min(point_segment_distance(a1, b0, b1))
        .min(point_segment_distance(b0, a0, a1))
        .min(point_segment_distance(b1, a0, a1))
}

/// A convex polygon, its vertices counter-clockwise.
#[derive(Clone, Debug, PartialEq)]
pub struct Polygon {
    pub vertices: Vec<Point>,
}

impl Polygon {
    /// The box of `size` (length along x, width along y) centred at `centre` and turned by `yaw`.
    pub fn rectangle(centre: Point, yaw: f64, size: [f64; 2]) -> Self {
        let (hx, hy) = (size[0] / 2.0, size[1] / 2.0);
        let corners = [[hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]];
        Self {
            vertices: corners.iter().map(|&p| transform(p, yaw, centre)).collect(),
        }
    }

    fn edges(&self) -> impl Iterator<Item = (Point, Point)> + '_ {
        let n = self.vertices.len();
        (0..n).map(move |i| (self.vertices[i], self.vertices[(i + 1) % n]))
    }

    /// Whether `p` is inside or on the boundary.
    pub fn contains(&self, p: Point) -> bool {
        self.edges().all(|(a, b)| cross(sub(b, a), sub(p, a)) >= 0.0)
    }

    /// Distance from `p` to the polygon (0 inside).
    pub fn distance_to_point(&self, p: Point) -> f64 {
        if self.contains(p) {
            return 0.0;
        }
        self.edges()
            .map(|(a, b)| point_segment_distance(p, a, b))
            .fold(f64::INFINITY, f64::min)
    }

    /// Distance from the segment `a`-`b` to the polygon (0 when they touch or it lies inside).
    pub fn distance_to_segment(&self, a: Point, b: Point) -> f64 {
        if self.contains(a) || self.contains(b) {
            return 0.0;
        }
        self.edges()
            .map(|(p, q)| segment_segment_distance(a, b, p, q))
            .fold(f64::INFINITY, f64::min)
    }

    /// Distance between two convex polygons (0 when they overlap).
    pub fn distance(&self, other: &Polygon) -> f64 {
        // Convex polygons overlap when a vertex of one lies in the other, or their edges cross; otherwise the
        // closest points lie on a pair of edges.
        if other.vertices.iter().any(|&p| self.contains(p)) || self.vertices.iter().any(|&p| other.contains(p)) {
            return 0.0;
        }
        let mut best = f64::INFINITY;
        for (a0, a1) in self.edges() {
            for (b0, b1) in other.edges() {
                best = best.min(segment_segment_distance(a0, a1, b0, b1));
            }
        }
        best
    }

    /// Where a ray from `origin` along the unit vector `dir` first meets the boundary: its length, or `None`.
    /// A ray that starts inside meets it at 0.
    pub fn ray_cast(&self, origin: Point, dir: Point) -> Option<f64> {
        if self.contains(origin) {
            return Some(0.0);
        }
        self.edges()
            .filter_map(|(a, b)| ray_segment(origin, dir, a, b))
            .min_by(f64::total_cmp)
    }
}

/// Where a ray from `origin` along `dir` meets the segment `a`-`b`, or `None`.
fn ray_segment(origin: Point, dir: Point, a: Point, b: Point) -> Option<f64> {
    let ab = sub(b, a);
    let denom = cross(dir, ab);
    if denom.abs() < 1e-15 {
        return None; // parallel: a ray along an edge meets the neighbouring edges instead
    }
    let ao = sub(a, origin);
    let t = cross(ao, ab) / denom;
    let u = cross(ao, dir) / denom;
    (t >= 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
}

/// Where a ray from `origin` along the unit vector `dir` meets the circle, or `None` (0 from inside).
pub fn ray_circle(origin: Point, dir: Point, centre: Point, radius: f64) -> Option<f64> {
    ray_ellipse(origin, dir, centre, 0.0, [radius, radius])
}

/// Where a ray from `origin` along the unit vector `dir` meets the ellipse of semi-axes `radii` (along its own
/// x and y) centred at `centre` and turned by `yaw`, or `None` (0 from inside). Exact: in the ellipse's frame,
/// scaled to the unit circle, the ray stays a line with the same parameter.
pub fn ray_ellipse(origin: Point, dir: Point, centre: Point, yaw: f64, radii: [f64; 2]) -> Option<f64> {
    let o = transform(sub(origin, centre), -yaw, [0.0, 0.0]);
    let d = transform(dir, -yaw, [0.0, 0.0]);
    let (o, d) = ([o[0] / radii[0], o[1] / radii[1]], [d[0] / radii[0], d[1] / radii[1]]);
    let c = dot(o, o) - 1.0;
    if c <= 0.0 {
        return Some(0.0);
    }
    let a = dot(d, d);
    let b = dot(o, d);
    let disc = b * b - a * c;
    if disc < 0.0 || b >= 0.0 {
        return None; // misses, or points away from it
    }
    Some((-b - disc.sqrt()) / a)
}

/// Vertices of the polygon that circumscribes the ellipse (every edge tangent to it).
const ELLIPSE_VERTICES: usize = 48;

/// The ellipse of semi-axes `radii` centred at `centre`, turned by `yaw`, as the circumscribing polygon of
/// [`ELLIPSE_VERTICES`] vertices: it holds the ellipse and is at most `max(radii) * (1 / cos(pi / n) - 1)`
/// (2.1 mm per metre of radius) outside it.
pub fn ellipse_polygon(centre: Point, yaw: f64, radii: [f64; 2]) -> Polygon {
    let n = ELLIPSE_VERTICES;
    // The unit circle's circumscribed n-gon, mapped by the ellipse's linear map, circumscribes the ellipse.
    let scale = 1.0 / (std::f64::consts::PI / n as f64).cos();
    let vertices = (0..n)
        .map(|i| {
            let a = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
            let p = [scale * radii[0] * a.cos(), scale * radii[1] * a.sin()];
            transform(p, yaw, centre)
        })
        .collect();
    Polygon { vertices }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EPS: f64 = 1e-12;

    #[test]
    fn point_and_segment_distances_at_known_points() {
        assert!((point_segment_distance([0.5, 2.0], [0.0, 0.0], [1.0, 0.0]) - 2.0).abs() < EPS);
        assert!((point_segment_distance([4.0, 4.0], [0.0, 0.0], [1.0, 0.0]) - 5.0).abs() < EPS, "to an end");
        assert_eq!(segment_segment_distance([0.0, -1.0], [0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]), 0.0);
        let d = segment_segment_distance([0.0, 0.0], [1.0, 0.0], [2.0, 1.0], [2.0, 3.0]);
        assert!((d - 2f64.sqrt()).abs() < EPS, "{d}");
        let parallel = segment_segment_distance([0.0, 0.0], [1.0, 0.0], [0.0, 0.3], [1.0, 0.3]);
        assert!((parallel - 0.3).abs() < EPS);
    }

    #[test]
    fn rectangles_overlap_touch_or_stand_apart() {
        let a = Polygon::rectangle([0.0, 0.0], 0.0, [2.0, 1.0]);
        assert!(a.contains([0.99, 0.49]) && !a.contains([1.01, 0.0]));
        assert_eq!(a.distance(&Polygon::rectangle([1.5, 0.0], 0.3, [1.0, 1.0])), 0.0, "overlap");
        let apart = a.distance(&Polygon::rectangle([3.0, 0.0], 0.0, [1.0, 1.0]));
        assert!((apart - 1.5).abs() < EPS, "{apart}");
        // A diamond (a 0.5 m square turned 45 deg) whose left corner is 0.2 m from the box's right side.
        let half_diagonal = 0.5 / 2f64.sqrt();
        let diamond = Polygon::rectangle([1.2 + half_diagonal, 0.0], std::f64::consts::FRAC_PI_4, [0.5, 0.5]);
        let d = a.distance(&diamond);
        assert!((d - 0.2).abs() < 1e-9, "{d}");
        // Crossed like a plus sign: no vertex inside the other, the edges cross.
        let long = Polygon::rectangle([0.0, 0.0], 0.0, [4.0, 0.2]);
        let tall = Polygon::rectangle([0.0, 0.0], 0.0, [0.2, 4.0]);
        assert_eq!(long.distance(&tall), 0.0);
    }

    #[test]
    fn rays_meet_boxes_circles_and_ellipses_where_the_algebra_says() {
        let b = Polygon::rectangle([3.0, 0.0], 0.0, [2.0, 2.0]);
        assert!((b.ray_cast([0.0, 0.0], [1.0, 0.0]).unwrap() - 2.0).abs() < EPS);
        assert_eq!(b.ray_cast([0.0, 0.0], [-1.0, 0.0]), None, "behind the ray");
        assert_eq!(b.ray_cast([3.0, 0.0], [0.0, 1.0]), Some(0.0), "from inside");
        let d = [0.6, 0.8];
        assert!((ray_circle([0.0, 0.0], d, [3.0, 4.0], 1.0).unwrap() - 4.0).abs() < EPS);
        assert_eq!(ray_circle([0.0, 0.0], [1.0, 0.0], [3.0, 4.0], 1.0), None);
        // An ellipse 1 m along x, 0.5 m along y at (5, 0): met at 4 along x; turned 90 deg, at 4.5.
        assert!((ray_ellipse([0.0, 0.0], [1.0, 0.0], [5.0, 0.0], 0.0, [1.0, 0.5]).unwrap() - 4.0).abs() < EPS);
        let turned = ray_ellipse([0.0, 0.0], [1.0, 0.0], [5.0, 0.0], std::f64::consts::FRAC_PI_2, [1.0, 0.5]);
        assert!((turned.unwrap() - 4.5).abs() < 1e-9);
    }

    #[test]
    fn the_ellipse_polygon_holds_the_ellipse_and_hugs_it() {
        let (centre, yaw, radii) = ([1.0, -2.0], 0.7, [0.6, 0.25]);
        let poly = ellipse_polygon(centre, yaw, radii);
        for i in 0..360 {
            let a = (i as f64).to_radians();
            let on_ellipse = transform([radii[0] * a.cos(), radii[1] * a.sin()], yaw, centre);
            assert!(poly.contains(on_ellipse), "point {i} deg of the ellipse is outside its polygon");
        }
        // Its area (shoelace) exceeds the ellipse's by n tan(pi/n) / pi - 1: 0.14 % for 48 vertices.
        let v = &poly.vertices;
        let area = (0..v.len()).map(|i| cross(v[i], v[(i + 1) % v.len()])).sum::<f64>() / 2.0;
        let ellipse = std::f64::consts::PI * radii[0] * radii[1];
        assert!(area > ellipse && area < ellipse * 1.0015, "{area} vs {ellipse}");
    }
}
