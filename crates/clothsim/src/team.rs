//! Fork–join for the many short passes of a frame.
//!
//! A frame runs a dozen passes per substep, most of them a few microseconds long. On a
//! general work-stealing pool each pass is a hand-off between threads, and the helpers
//! fall asleep in the short sequential stretches between passes: on two threads the
//! simulator ran slower than on one. A [`Team`] keeps its helpers for the whole frame
//! instead: they spin between passes and claim the items of each pass as it is published,
//! the calling thread claiming items too and waiting until all are done.
//!
//! Items are claimed in any order by any thread, so each item must write only its own
//! part of the output (see [`SplitMut`]); which thread ran an item never changes the
//! result. Nobody waits for a helper to arrive: a pass whose helpers are busy elsewhere is
//! run by the calling thread alone, so a team inside a busy pool (many scenes stepped in
//! parallel) costs one task spawn per frame and cannot deadlock.

use std::cell::Cell;
use std::marker::PhantomData;
use std::ops::Range;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};

/// Spins between checks before a helper starts yielding its core.
const SPINS_BEFORE_YIELD: u32 = 1 << 12;

/// The threads stepping one frame. Built by [`with_team`]; [`Team::solo`] runs everything
/// on the calling thread.
pub(crate) struct Team<'s> {
    shared: Option<&'s Shared>,
    /// Number of the last pass published (wraps).
    epoch: Cell<u16>,
}

/// What the team's threads share.
struct Shared {
    /// The pass being run: epoch (bits 48..64) and the items not yet claimed, `front..back`
    /// (back in bits 24..48, front in 0..24). The calling thread claims from the front,
    /// helpers from the back, so that each thread keeps to the same end of the cloth pass
    /// after pass (and in its own core's cache).
    claim: AtomicU64,
    /// Items finished by the helpers in the current pass.
    done: AtomicUsize,
    /// The pass's function, for even and odd epochs: a pointer to a `&dyn Fn(usize)` on
    /// the calling thread's stack, valid while any item of its pass is unfinished.
    jobs: [AtomicPtr<()>; 2],
    /// Set when the frame ends: the helpers return.
    end: AtomicBool,
    /// Set when an item panicked on a helper.
    panicked: AtomicBool,
}

type Job<'f> = &'f (dyn Fn(usize) + Sync);

const ITEM_BITS: u32 = 24;
const ITEM_MASK: u64 = (1 << ITEM_BITS) - 1;

impl Shared {
    /// Claims an item of the current pass, the first one left or (`from_back`) the last:
    /// (epoch, item).
    fn claim(&self, from_back: bool) -> Option<(u16, usize)> {
        let mut v = self.claim.load(Ordering::Acquire);
        loop {
            let (front, back) = (v & ITEM_MASK, (v >> ITEM_BITS) & ITEM_MASK);
            if front >= back {
                return None;
            }
            let (claimed, item) = if from_back {
                (v - (1 << ITEM_BITS), back - 1)
            } else {
                (v + 1, front)
            };
            match self
                .claim
                .compare_exchange_weak(v, claimed, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => return Some(((v >> (2 * ITEM_BITS)) as u16, item as usize)),
                Err(now) => v = now,
            }
        }
    }

    /// A helper's loop: claim and run items until the frame ends.
    fn help(&self) {
        let mut idle = 0u32;
        loop {
            if let Some((epoch, item)) = self.claim(true) {
                let job = self.jobs[usize::from(epoch & 1)].load(Ordering::Acquire);
                // SAFETY: `job` points to the pass's `Job` of this epoch, which the calling
                // thread keeps alive until every claimed item is done, and this item is
                // not done yet.
                let job = unsafe { *(job as *const Job) };
                if catch_unwind(AssertUnwindSafe(|| job(item))).is_err() {
                    self.panicked.store(true, Ordering::Relaxed);
                }
                self.done.fetch_add(1, Ordering::Release);
                idle = 0;
            } else if self.end.load(Ordering::Acquire) {
                return;
            } else if idle < SPINS_BEFORE_YIELD {
                idle += 1;
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }
}

/// Ends the frame (releases the helpers) when dropped, also on unwinding.
struct EndOnDrop<'s>(&'s Shared);

impl Drop for EndOnDrop<'_> {
    fn drop(&mut self) {
        self.0.end.store(true, Ordering::Release);
    }
}

/// Runs `f` with a team of up to `max_threads` of the current rayon pool's threads (the
/// global pool outside one): the calling thread and one helper task per other thread,
/// spawned on the pool.
pub(crate) fn with_team<R>(max_threads: usize, f: impl FnOnce(&Team) -> R) -> R {
    let helpers = rayon::current_num_threads()
        .min(max_threads)
        .saturating_sub(1);
    if helpers == 0 {
        return f(&Team::solo());
    }
    let shared = Shared {
        claim: AtomicU64::new(0),
        done: AtomicUsize::new(0),
        jobs: [AtomicPtr::default(), AtomicPtr::default()],
        end: AtomicBool::new(false),
        panicked: AtomicBool::new(false),
    };
    rayon::in_place_scope(|scope| {
        for _ in 0..helpers {
            scope.spawn(|_| shared.help());
        }
        let _end = EndOnDrop(&shared);
        f(&Team {
            shared: Some(&shared),
            epoch: Cell::new(0),
        })
    })
}

impl Team<'_> {
    /// A team of the calling thread alone.
    pub fn solo() -> Self {
        Team {
            shared: None,
            epoch: Cell::new(0),
        }
    }

    /// Runs `f(item)` for every item in `0..count`, spread over the team, and returns when
    /// all are done.
    pub fn for_each(&self, count: usize, f: impl Fn(usize) + Sync) {
        let Some(shared) = self
            .shared
            .filter(|_| count > 1 && count <= ITEM_MASK as usize)
        else {
            (0..count).for_each(f);
            return;
        };
        let job: Job = &f;
        let epoch = self.epoch.get().wrapping_add(1);
        self.epoch.set(epoch);
        shared.done.store(0, Ordering::Relaxed);
        shared.jobs[usize::from(epoch & 1)].store(&job as *const Job as *mut (), Ordering::Relaxed);
        let packed = (u64::from(epoch) << (2 * ITEM_BITS)) | ((count as u64) << ITEM_BITS);
        shared.claim.store(packed, Ordering::Release);
        // The helpers read `job` until their items are done: wait for them even if an
        // item of this thread panics.
        let mut mine = 0;
        let ran = catch_unwind(AssertUnwindSafe(|| {
            while let Some((_, item)) = shared.claim(false) {
                mine += 1;
                f(item);
            }
        }));
        while shared.done.load(Ordering::Acquire) + mine < count {
            std::hint::spin_loop();
        }
        if let Err(panic) = ran {
            std::panic::resume_unwind(panic);
        }
        if shared.panicked.load(Ordering::Relaxed) {
            panic!("a pass of the simulation panicked on a helper thread");
        }
    }

    /// Runs `f(range)` for consecutive ranges of `chunk` indices covering `0..len`.
    pub fn for_each_chunk(&self, len: usize, chunk: usize, f: impl Fn(Range<usize>) + Sync) {
        let chunk = chunk.max(1);
        self.for_each(len.div_ceil(chunk), |c| {
            f(c * chunk..((c + 1) * chunk).min(len))
        });
    }
}

/// A mutable slice whose disjoint parts the items of one pass write at the same time.
pub(crate) struct SplitMut<'a, T> {
    ptr: *mut T,
    len: usize,
    _slice: PhantomData<&'a mut [T]>,
}

// SAFETY: parts handed to different threads never overlap (the contract of `part`), so
// sharing the slice is like sending its parts.
unsafe impl<T: Send> Sync for SplitMut<'_, T> {}

impl<'a, T> SplitMut<'a, T> {
    pub fn new(slice: &'a mut [T]) -> Self {
        Self {
            ptr: slice.as_mut_ptr(),
            len: slice.len(),
            _slice: PhantomData,
        }
    }

    /// The elements `range`.
    ///
    /// # Safety
    /// No two parts in use at the same time may overlap.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn part(&self, range: Range<usize>) -> &'a mut [T] {
        assert!(range.start <= range.end && range.end <= self.len);
        // SAFETY: in bounds (checked), and not aliased (the caller's contract).
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(range.start), range.len()) }
    }

    /// Element `i`, unchecked.
    ///
    /// # Safety
    /// `i` is in bounds, and no two parts in use at the same time overlap.
    #[allow(clippy::mut_from_ref)]
    #[inline]
    pub unsafe fn get_unchecked(&self, i: usize) -> &'a mut T {
        debug_assert!(i < self.len);
        // SAFETY: the caller's contract.
        unsafe { &mut *self.ptr.add(i) }
    }

    /// Element `i`.
    ///
    /// # Safety
    /// As for [`Self::part`].
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn item(&self, i: usize) -> &'a mut T {
        // SAFETY: the caller's contract.
        unsafe { &mut self.part(i..i + 1)[0] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_runs_once_whatever_the_threads() {
        // (pool threads, team threads at most)
        for (threads, most) in [(1, usize::MAX), (2, usize::MAX), (3, usize::MAX), (3, 2)] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                with_team(most, |team| {
                    for count in [0, 1, 2, 7, 1000] {
                        let mut hits = vec![0u32; count];
                        let out = SplitMut::new(&mut hits);
                        for _ in 0..3 {
                            // SAFETY: each item writes its own element.
                            team.for_each(count, |i| unsafe { *out.item(i) += 1 });
                        }
                        assert!(hits.iter().all(|&h| h == 3), "{threads} threads: {hits:?}");
                    }
                    let mut sums = vec![0usize; 10];
                    let out = SplitMut::new(&mut sums);
                    team.for_each_chunk(95, 10, |r| {
                        let (k, sum) = (r.start / 10, r.sum());
                        // SAFETY: chunk k is this item's own.
                        unsafe { *out.item(k) = sum };
                    });
                    assert_eq!(sums.iter().sum::<usize>(), (0..95).sum());
                    assert_eq!(sums[9], (90..95).sum());
                });
            });
        }
    }

    #[test]
    fn a_team_inside_a_busy_pool_finishes() {
        // Many teams at once on two threads: most passes find no helper free.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let totals: Vec<usize> = pool.install(|| {
            use rayon::prelude::*;
            (0..16)
                .into_par_iter()
                .map(|k| {
                    with_team(usize::MAX, |team| {
                        let mut v = vec![0usize; 64];
                        let out = SplitMut::new(&mut v);
                        for _ in 0..50 {
                            // SAFETY: each item writes its own element.
                            team.for_each(64, |i| unsafe { *out.item(i) += i + k });
                        }
                        v.iter().sum()
                    })
                })
                .collect()
        });
        for (k, total) in totals.iter().enumerate() {
            assert_eq!(*total, 50 * ((0..64).sum::<usize>() + 64 * k));
        }
    }
}
