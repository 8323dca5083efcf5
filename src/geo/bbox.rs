//! Bounding boxes, as `geo`'s [`Rect`]: the one fold that every extent of the project (points in
//! metres, lat/lon boxes, tile positions) is computed with.

use geo::{Coord, Rect};

/// The smallest rectangle holding every point; `None` for no points. NaN coordinates are
/// ignored where a finite one exists (`f64::min` / `f64::max`).
pub fn bounds(points: impl IntoIterator<Item = Coord>) -> Option<Rect> {
    let mut it = points.into_iter();
    let first = it.next()?;
    let (lo, hi) = it.fold((first, first), |(lo, hi), p| {
        (Coord { x: lo.x.min(p.x), y: lo.y.min(p.y) }, Coord { x: hi.x.max(p.x), y: hi.y.max(p.y) })
    });
    Some(Rect::new(lo, hi))
}

/// [`bounds`] of `[x, y]` pairs.
pub fn bounds_xy(points: impl IntoIterator<Item = [f64; 2]>) -> Option<Rect> {
    bounds(points.into_iter().map(|[x, y]| Coord { x, y }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_of_points() {
        assert_eq!(bounds_xy([]), None);
        let r = bounds_xy([[1.0, 5.0], [-2.0, 7.0], [3.0, -1.0]]).unwrap();
        assert_eq!((r.min(), r.max()), (Coord { x: -2.0, y: -1.0 }, Coord { x: 3.0, y: 7.0 }));
        let one = bounds_xy([[4.0, 4.0]]).unwrap();
        assert_eq!(one.min(), one.max());
    }
}
