//! Pairing colour and depth images by their sensor stamps: the newest colour image that has a
//! depth image within the tolerance, newer than the last pair handed out.

use ros2_io::msg::sensor_msgs::Image;
use std::collections::VecDeque;

/// An image with its sensor stamp (`header.stamp`, ns since the Unix epoch) and when it came
/// off the wire (CLOCK_MONOTONIC).
#[derive(Debug, Clone)]
pub struct Stamped {
    pub stamp_ns: u64,
    pub received_ns: u64,
    pub image: Image,
}

impl Stamped {
    pub fn new(image: Image, received_ns: u64) -> Self {
        Stamped {
            stamp_ns: image.header.stamp.as_nanos(),
            received_ns,
            image,
        }
    }
}

/// Images waiting for a partner. Keeps the last few of each: a depth image arriving a frame
/// late still finds its colour image.
#[derive(Debug)]
pub struct Pairing {
    colors: VecDeque<Stamped>,
    depths: VecDeque<Stamped>,
    tolerance_ns: u64,
    last_ns: Option<u64>,
}

/// Images kept per stream.
const KEEP: usize = 4;

impl Pairing {
    pub fn new(tolerance_ns: u64) -> Self {
        Pairing {
            colors: VecDeque::new(),
            depths: VecDeque::new(),
            tolerance_ns,
            last_ns: None,
        }
    }

    pub fn push_color(&mut self, image: Stamped) {
        // A stamp before the last pair's: the driver (or a bag) restarted, pair afresh.
        if self.last_ns.is_some_and(|l| image.stamp_ns < l) {
            self.last_ns = None;
        }
        push(&mut self.colors, image);
    }

    pub fn push_depth(&mut self, image: Stamped) {
        push(&mut self.depths, image);
    }

    /// The newest (colour, depth) pair within the tolerance and newer than the last one
    /// taken; it and everything older leave the queues.
    pub fn take_newest(&mut self) -> Option<(Stamped, Stamped)> {
        let last = self.last_ns;
        let (ci, di) = self
            .colors
            .iter()
            .enumerate()
            .rev()
            .filter(|(_, c)| last.is_none_or(|l| c.stamp_ns > l))
            .find_map(|(ci, c)| {
                let (di, d) = self
                    .depths
                    .iter()
                    .enumerate()
                    .min_by_key(|(_, d)| d.stamp_ns.abs_diff(c.stamp_ns))?;
                (d.stamp_ns.abs_diff(c.stamp_ns) <= self.tolerance_ns).then_some((ci, di))
            })?;
        let color = self.colors.drain(..=ci).next_back()?;
        let depth = self.depths.drain(..=di).next_back()?;
        self.last_ns = Some(color.stamp_ns);
        Some((color, depth))
    }

    /// The closest stamps of the two streams, when both have images but none pair: for the
    /// message that says why no frame comes.
    pub fn closest_miss_ns(&self) -> Option<u64> {
        self.colors
            .iter()
            .flat_map(|c| {
                self.depths
                    .iter()
                    .map(move |d| c.stamp_ns.abs_diff(d.stamp_ns))
            })
            .min()
    }
}

fn push(queue: &mut VecDeque<Stamped>, image: Stamped) {
    // A stamp going backwards (a driver or a bag restarted) starts the stream afresh.
    if queue.back().is_some_and(|b| b.stamp_ns > image.stamp_ns) {
        queue.clear();
    }
    if queue.len() == KEEP {
        queue.pop_front();
    }
    queue.push_back(image);
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2_io::msg::builtin_interfaces::Time;

    const MS: u64 = 1_000_000;

    fn at(ms: u64) -> Stamped {
        let mut image = Image::default();
        image.header.stamp = Time::from_nanos(1_000_000 * MS + ms * MS);
        Stamped::new(image, ms)
    }

    fn ms(s: &Stamped) -> u64 {
        s.stamp_ns / MS - 1_000_000
    }

    #[test]
    fn the_newest_colour_with_a_depth_in_tolerance_is_taken_once() {
        let mut p = Pairing::new(5 * MS);
        p.push_color(at(0));
        p.push_color(at(33));
        p.push_depth(at(2));
        p.push_depth(at(35));
        let (c, d) = p.take_newest().unwrap();
        assert_eq!((ms(&c), ms(&d)), (33, 35));
        assert!(
            p.take_newest().is_none(),
            "the same pair twice, or an older one after it"
        );
        p.push_depth(at(68));
        assert!(p.take_newest().is_none(), "depth alone");
        p.push_color(at(66));
        assert_eq!(ms(&p.take_newest().unwrap().0), 66);
    }

    #[test]
    fn a_late_depth_still_finds_its_colour() {
        let mut p = Pairing::new(5 * MS);
        p.push_color(at(0));
        p.push_color(at(33));
        p.push_depth(at(1));
        let (c, d) = p.take_newest().unwrap();
        assert_eq!((ms(&c), ms(&d)), (0, 1));
        p.push_depth(at(34));
        assert_eq!(ms(&p.take_newest().unwrap().0), 33);
    }

    #[test]
    fn stamps_too_far_apart_never_pair_and_the_miss_is_measured() {
        let mut p = Pairing::new(5 * MS);
        p.push_color(at(0));
        p.push_depth(at(16));
        assert!(p.take_newest().is_none());
        assert_eq!(p.closest_miss_ns(), Some(16 * MS));
    }

    #[test]
    fn a_stamp_going_back_restarts_the_stream() {
        let mut p = Pairing::new(5 * MS);
        p.push_color(at(100));
        p.push_depth(at(100));
        p.take_newest().unwrap();
        p.push_color(at(10));
        p.push_depth(at(10));
        // Older than the last pair: the driver restarted, and its frames pair again.
        assert_eq!(ms(&p.take_newest().unwrap().0), 10);
    }
}
