//! Drawing primitives with the exact pixel semantics of OpenCV 4.8–4.10 (`imgproc/drawing.cpp`):
//! 8-connected Bresenham `Line`, open `polylines` of thickness 1, and `fillPoly` with its outline
//! `Line`s and scan-line `FillEdgeCollection` (fixed point, 16 fractional bits). The shipped OPAL
//! rasters and the goldens were made with this family (see `golden-raster/README.md`).
//!
//! All primitives draw class values into a [`Plane`] that keeps the *smallest* non-zero value
//! per pixel. That is the reference's per-class binary masks followed by `argmax` over the
//! channel's groups, without materialising one mask per class.
//!
//! `geo-rasterize` is not used: its GDAL-style pixel-centre rule differs from OpenCV's on every
//! polygon edge, so it cannot reproduce the goldens.

/// One channel of a raster, row-major, `width * height` bytes.
pub struct Plane<'a> {
    data: &'a mut [u8],
    width: i64,
    height: i64,
}

impl<'a> Plane<'a> {
    pub fn new(data: &'a mut [u8], width: usize, height: usize) -> Plane<'a> {
        assert_eq!(data.len(), width * height, "plane buffer size");
        Plane { data, width: width as i64, height: height as i64 }
    }

    #[inline]
    fn put(&mut self, x: i64, y: i64, v: u8) {
        let p = &mut self.data[(y * self.width + x) as usize];
        if *p == 0 || v < *p {
            *p = v;
        }
    }

    /// Set one pixel if it lies on the plane.
    #[inline]
    pub fn point(&mut self, x: i64, y: i64, v: u8) {
        if x >= 0 && y >= 0 && x < self.width && y < self.height {
            self.put(x, y, v);
        }
    }

    fn inside(&self, p: [i64; 2]) -> bool {
        p[0] >= 0 && p[1] >= 0 && p[0] < self.width && p[1] < self.height
    }
}

/// `cv::clipLine` (the `Size2l` / `Point2l` version): clip a segment to the image
/// `[0, w-1] x [0, h-1]`; `false` if nothing of it is inside. May move the points even then.
pub fn clip_line(w: i64, h: i64, p1: &mut [i64; 2], p2: &mut [i64; 2]) -> bool {
    if w <= 0 || h <= 0 {
        return false;
    }
    let (right, bottom) = (w - 1, h - 1);
    let [mut x1, mut y1] = *p1;
    let [mut x2, mut y2] = *p2;
    let code = |x: i64, y: i64| -> i32 {
        (x < 0) as i32 + (x > right) as i32 * 2 + (y < 0) as i32 * 4 + (y > bottom) as i32 * 8
    };
    let mut c1 = code(x1, y1);
    let mut c2 = code(x2, y2);
    if (c1 & c2) == 0 && (c1 | c2) != 0 {
        if c1 & 12 != 0 {
            let a = if c1 < 8 { 0 } else { bottom };
            x1 += ((a - y1) as f64 * (x2 - x1) as f64 / (y2 - y1) as f64) as i64;
            y1 = a;
            c1 = (x1 < 0) as i32 + (x1 > right) as i32 * 2;
        }
        if c2 & 12 != 0 {
            let a = if c2 < 8 { 0 } else { bottom };
            x2 += ((a - y2) as f64 * (x2 - x1) as f64 / (y2 - y1) as f64) as i64;
            y2 = a;
            c2 = (x2 < 0) as i32 + (x2 > right) as i32 * 2;
        }
        if (c1 & c2) == 0 && (c1 | c2) != 0 {
            if c1 != 0 {
                let a = if c1 == 1 { 0 } else { right };
                y1 += ((a - x1) as f64 * (y2 - y1) as f64 / (x2 - x1) as f64) as i64;
                x1 = a;
                c1 = 0;
            }
            if c2 != 0 {
                let a = if c2 == 1 { 0 } else { right };
                y2 += ((a - x2) as f64 * (y2 - y1) as f64 / (x2 - x1) as f64) as i64;
                x2 = a;
                c2 = 0;
            }
        }
    }
    *p1 = [x1, y1];
    *p2 = [x2, y2];
    (c1 | c2) == 0
}

/// `Line` with 8-connectivity through `LineIterator(img, p0, p1, 8, leftToRight = true)`.
pub fn line(plane: &mut Plane, mut p0: [i64; 2], mut p1: [i64; 2], v: u8) {
    if (!plane.inside(p0) || !plane.inside(p1)) && !clip_line(plane.width, plane.height, &mut p0, &mut p1) {
        return;
    }
    let mut dx = p1[0] - p0[0];
    let mut dy = p1[1] - p0[1];
    if dx < 0 {
        dx = -dx;
        dy = -dy;
        std::mem::swap(&mut p0, &mut p1);
    }
    let sy = if dy < 0 { -1 } else { 1 };
    dy = dy.abs();
    let vert = dy > dx;
    if vert {
        std::mem::swap(&mut dx, &mut dy);
    }
    let mut err = dx - (dy + dy);
    let plus_delta = dx + dx;
    let minus_delta = -(dy + dy);
    let [mut x, mut y] = p0;
    for _ in 0..=dx {
        plane.put(x, y, v);
        let minor = err < 0;
        err += minus_delta + if minor { plus_delta } else { 0 };
        if vert {
            y += sy;
            if minor {
                x += 1;
            }
        } else {
            x += 1;
            if minor {
                y += sy;
            }
        }
    }
}

/// `cv::polylines(isClosed = false, thickness = 1, LINE_8)` on integer vertices.
pub fn polyline(plane: &mut Plane, pts: &[[i64; 2]], v: u8) {
    for w in pts.windows(2) {
        line(plane, w[0], w[1], v);
    }
}

const XY_SHIFT: i64 = 16;
const XY_ONE: i64 = 1 << XY_SHIFT;
const NIL: usize = usize::MAX;

#[derive(Clone, Copy)]
struct PolyEdge {
    y0: i64,
    y1: i64,
    x: i64,
    dx: i64,
    next: usize,
}

/// `CollectPolyEdges` (4.8–4.10): draw the ring's outline with `Line` and collect its
/// non-horizontal edges, using clipped end points for edges that leave the image.
fn collect_poly_edges(plane: &mut Plane, v: &[[i64; 2]], edges: &mut Vec<PolyEdge>, value: u8) {
    let Some(&last) = v.last() else { return };
    let mut pt0 = [last[0] << XY_SHIFT, last[1]];
    for p in v {
        let pt1 = [p[0] << XY_SHIFT, p[1]];
        let (mut pt0c, mut pt1c) = (pt0, pt1);
        let mut t0 = [(pt0[0] + (XY_ONE >> 1)) >> XY_SHIFT, pt0[1]];
        let mut t1 = [(pt1[0] + (XY_ONE >> 1)) >> XY_SHIFT, pt1[1]];
        line(plane, t0, t1, value);
        if !plane.inside(t0) || !plane.inside(t1) {
            clip_line(plane.width, plane.height, &mut t0, &mut t1);
            if t0[1] != t1[1] {
                pt0c = [t0[0] << XY_SHIFT, t0[1]];
                pt1c = [t1[0] << XY_SHIFT, t1[1]];
            }
        } else {
            pt0c[0] += XY_ONE >> 1;
            pt1c[0] += XY_ONE >> 1;
        }
        if pt0[1] != pt1[1] {
            let dx = (pt1c[0] - pt0c[0]) / (pt1c[1] - pt0c[1]);
            let edge = if pt0[1] < pt1[1] {
                PolyEdge { y0: pt0[1], y1: pt1[1], x: pt0c[0] + (pt0[1] - pt0c[1]) * dx, dx, next: NIL }
            } else {
                PolyEdge { y0: pt1[1], y1: pt0[1], x: pt1c[0] + (pt1[1] - pt1c[1]) * dx, dx, next: NIL }
            };
            edges.push(edge);
        }
        pt0 = pt1;
    }
}

/// `FillEdgeCollection` for 8-bit, non-antialiased fills: an active-edge scan line fill with
/// pairs of edges bounding each span (even-odd).
fn fill_edge_collection(plane: &mut Plane, edges: &mut Vec<PolyEdge>, value: u8) {
    let total = edges.len();
    if total < 2 {
        return;
    }
    let (w, h) = (plane.width, plane.height);
    let (mut y_min, mut y_max) = (i64::MAX, i64::MIN);
    let (mut x_min, mut x_max) = (i64::MAX, -1i64);
    for e in edges.iter() {
        let x1 = e.x + (e.y1 - e.y0) * e.dx;
        y_min = y_min.min(e.y0);
        y_max = y_max.max(e.y1);
        x_min = x_min.min(e.x).min(x1);
        x_max = x_max.max(e.x).max(x1);
    }
    if y_max < 0 || y_min >= h || x_max < 0 || x_min >= (w << XY_SHIFT) {
        return;
    }
    if y_min < 0 {
        skip_rows_above(edges);
    }
    let total = edges.len();
    if total < 2 {
        return;
    }
    edges.sort_unstable_by_key(|e| (e.y0, e.x, e.dx));
    // sentinel at `total` (never reached by y), list head at `total + 1`
    edges.push(PolyEdge { y0: i64::MAX, y1: 0, x: 0, dx: 0, next: NIL });
    edges.push(PolyEdge { y0: 0, y1: 0, x: 0, dx: 0, next: NIL });
    let head = total + 1;
    let mut i = 0usize;
    let y_max = y_max.min(h);
    let mut y = edges[0].y0;
    while y < y_max {
        let mut draw = false;
        let clipline = y < 0;
        let mut prelast = head;
        let mut last = edges[head].next;
        while last != NIL || edges[i].y0 == y {
            if last != NIL && edges[last].y1 == y {
                // the edge ends on this row: drop it
                edges[prelast].next = edges[last].next;
                last = edges[last].next;
                continue;
            }
            let keep_prelast = prelast;
            if last != NIL && (edges[i].y0 > y || edges[last].x < edges[i].x) {
                prelast = last;
                last = edges[last].next;
            } else if i < total {
                // the next edge starts on this row: insert it
                edges[prelast].next = i;
                edges[i].next = last;
                prelast = i;
                i += 1;
            } else {
                break;
            }
            if draw {
                if !clipline {
                    draw_span(plane, edges[keep_prelast].x, edges[prelast].x, y, value);
                }
                edges[keep_prelast].x += edges[keep_prelast].dx;
                edges[prelast].x += edges[prelast].dx;
            }
            draw = !draw;
        }
        sort_active_by_x(edges, head);
        y += 1;
    }
}

/// Fill row `y` between the fixed-point x positions `a` and `b` (either order), clipped to the
/// plane.
fn draw_span(plane: &mut Plane, a: i64, b: i64, y: i64, value: u8) {
    let (x1, x2) = if a > b { (b >> XY_SHIFT, a >> XY_SHIFT) } else { (a >> XY_SHIFT, b >> XY_SHIFT) };
    if x1 < plane.width && x2 >= 0 {
        for x in x1.max(0)..=x2.min(plane.width - 1) {
            plane.put(x, y, value);
        }
    }
}

/// Keep the active edge list (linked from `head`) sorted by x: OpenCV's bubble sort, which
/// stops at the last exchange of the pass before.
fn sort_active_by_x(edges: &mut [PolyEdge], head: usize) {
    let mut keep_prelast = NIL;
    loop {
        let mut prelast = head;
        let mut last = edges[head].next;
        let mut last_exchange = NIL;
        while last != keep_prelast && last != NIL && edges[last].next != NIL {
            let te = edges[last].next;
            if edges[last].x > edges[te].x {
                edges[prelast].next = te;
                edges[last].next = edges[te].next;
                edges[te].next = last;
                prelast = te;
                last_exchange = prelast;
            } else {
                prelast = last;
                last = te;
            }
        }
        if last_exchange == NIL {
            break;
        }
        keep_prelast = last_exchange;
        if keep_prelast == edges[head].next || keep_prelast == head {
            break;
        }
    }
}

/// Advance the edges over the rows above the image, which OpenCV walks without drawing.
///
/// Over those rows every active edge moves by exactly `dx` per row (the active set of closed
/// rings is always even, so every edge is one of a pair), edges that end above row 0 never
/// draw, and the order of the active list only decides how x values pair up, which the sorted
/// order at row 0 reproduces. So starting every edge at row 0 gives the same pixels, without
/// the per-row work for polygons that extend far above the tile.
fn skip_rows_above(edges: &mut Vec<PolyEdge>) {
    edges.retain(|e| e.y1 > 0);
    for e in edges.iter_mut().filter(|e| e.y0 < 0) {
        e.x += -e.y0 * e.dx;
        e.y0 = 0;
    }
}

/// `cv::fillPoly(img, rings, value, LINE_8, shift = 0)`: all rings in one call, so inner rings
/// are holes; every ring's outline is drawn too.
pub fn fill_poly(plane: &mut Plane, rings: &[Vec<[i64; 2]>], value: u8) {
    let mut edges = Vec::with_capacity(rings.iter().map(|r| r.len()).sum::<usize>() + 2);
    for r in rings {
        collect_poly_edges(plane, r, &mut edges, value);
    }
    fill_edge_collection(plane, &mut edges, value);
}

/// A polygon with holes (`--areas osmium`): ring by ring in order of `depth`, a ring of even
/// depth sets the pixels of its `fill_poly` (outline included) and one of odd depth clears
/// them, so a hole has no rim of fill and rings of equal depth never cancel. `scratch` is
/// working memory (resized to the plane; left zeroed).
pub fn fill_nested(plane: &mut Plane, rings: &[Vec<[i64; 2]>], depth: &[u32], value: u8, scratch: &mut Vec<u8>) {
    let (w, h) = (plane.width as usize, plane.height as usize);
    scratch.resize(2 * w * h, 0);
    let (area, ring) = scratch.split_at_mut(w * h);
    let mut levels: Vec<u32> = depth.to_vec();
    levels.sort_unstable();
    levels.dedup();
    for d in levels {
        for (r, _) in rings.iter().zip(depth).filter(|(_, k)| **k == d) {
            fill_poly(&mut Plane::new(ring, w, h), std::slice::from_ref(r), 1);
        }
        for (a, r) in area.iter_mut().zip(ring.iter_mut()) {
            if *r != 0 {
                *a = u8::from(d % 2 == 0);
                *r = 0;
            }
        }
    }
    for (i, a) in area.iter_mut().enumerate() {
        if *a != 0 {
            plane.put((i % w) as i64, (i / w) as i64, value);
            *a = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn render(w: usize, h: usize, f: impl FnOnce(&mut Plane)) -> Vec<u8> {
        let mut buf = vec![0u8; w * h];
        f(&mut Plane::new(&mut buf, w, h));
        buf
    }

    fn rows(buf: &[u8], w: usize) -> Vec<String> {
        buf.chunks(w).map(|r| r.iter().map(|&v| if v > 0 { '#' } else { '.' }).collect()).collect()
    }

    #[test]
    fn bresenham_line_is_8_connected_and_symmetric_in_direction() {
        let a = render(11, 4, |p| line(p, [0, 0], [10, 3], 1));
        let b = render(11, 4, |p| line(p, [10, 3], [0, 0], 1));
        assert_eq!(a, b, "left-to-right drawing makes direction irrelevant");
        assert_eq!(a.iter().filter(|&&v| v > 0).count(), 11);
        assert_eq!(rows(&a, 11)[0], "##.........");
    }

    #[test]
    fn clipped_line_stays_inside() {
        let a = render(5, 5, |p| line(p, [-10, 2], [20, 2], 1));
        assert_eq!(rows(&a, 5)[2], "#####");
        assert_eq!(a.iter().filter(|&&v| v > 0).count(), 5);
        let b = render(5, 5, |p| line(p, [-10, -3], [-2, 20], 1));
        assert!(b.iter().all(|&v| v == 0));
    }

    #[test]
    fn fill_square_with_hole_even_odd() {
        let outer = vec![[1, 1], [8, 1], [8, 8], [1, 8], [1, 1]];
        let inner = vec![[3, 3], [6, 3], [6, 6], [3, 6], [3, 3]];
        let a = render(10, 10, |p| fill_poly(p, &[outer, inner], 1));
        let r = rows(&a, 10);
        assert_eq!(r[1], ".########.");
        assert_eq!(r[2], ".########.");
        assert_eq!(r[4], ".###..###.");
        assert_eq!(r[8], ".########.");
        assert_eq!(r[0], "..........");
    }

    #[test]
    fn nested_fill_has_holes_without_rims_and_islands_in_them() {
        let sq = |a: i64, b: i64| vec![[a, a], [b, a], [b, b], [a, b], [a, a]];
        let (land, lake, island) = (sq(1, 12), sq(3, 10), sq(6, 7));
        let mut scratch = Vec::new();
        let a = render(14, 14, |p| fill_nested(p, &[land.clone(), lake.clone(), island], &[0, 1, 2], 4, &mut scratch));
        let rows = rows(&a, 14);
        assert_eq!(rows[2], ".############.");
        // the lake's ring (row 3) is water, not a rim of land; the island is land
        assert_eq!(rows[3], ".##........##.");
        assert_eq!(rows[6], ".##...##...##.");
        assert!(scratch.iter().all(|&v| v == 0), "scratch left zeroed");
        // two equal outer rings do not cancel
        let b = render(14, 14, |p| fill_nested(p, &[land.clone(), land.clone()], &[0, 0], 4, &mut scratch));
        assert_eq!(b, render(14, 14, |p| fill_poly(p, &[land], 4)));
    }

    #[test]
    fn min_value_wins() {
        let a = render(3, 1, |p| {
            line(p, [0, 0], [2, 0], 5);
            p.point(1, 0, 2);
            p.point(2, 0, 9);
        });
        assert_eq!(a, vec![5, 2, 5]);
    }
}
