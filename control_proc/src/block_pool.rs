//! A fixed-block memory pool for the control loop's thread, meant to sit behind the process's
//! `#[global_allocator]`, so the loop makes no system-allocator call after start-up.
//!
//! Why it exists: iceoryx2 0.10 allocates a reference-counted shared state for every loaned
//! sample (`SampleMutUninit::new` -> `ChunkMutSharedState::new` -> the `ipc::Service`'s
//! `ArcThreadSafetyPolicy`, `SingleThreaded::new` = `Rc::new`, 48 bytes) and frees it in
//! `send`. Every publishing path (`loan`, `loan_uninit`, `send_copy`) goes through it and no
//! publisher option preallocates it, so a 500 Hz loop would malloc and free once per
//! published sample inside the library. The pool serves those small blocks from static memory.
//!
//! Safe by construction: a block's ownership is one bit of an atomic bitmap, taken with
//! `fetch_or` and returned with `fetch_and`. No free list means no ABA and no block handed out
//! twice; no locks and no syscalls. Frees are routed by address, so a block freed on any
//! thread comes back to the pool and every other pointer goes back to the inner allocator.
//! Only threads that opted in ([`serve_this_thread`]) draw from the pool, so helper
//! threads cannot drain it; anything larger than a block, over-aligned, or asked for while the
//! pool is full goes to the inner allocator (counted in [`PoolStats::overflowed`]).

use std::alloc::{GlobalAlloc, Layout};
use std::cell::{Cell, UnsafeCell};
use std::sync::atomic::{AtomicU64, Ordering};

/// Size (and alignment) of one block: iceoryx2's 48-byte shared state fits with room.
pub const BLOCK_BYTES: usize = 64;

/// Blocks per bitmap word.
const PER_GROUP: usize = 64;

#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Block([u8; BLOCK_BYTES]);

thread_local! {
    // Const-initialised and without a destructor: reading it never allocates.
    static SERVED_HERE: Cell<bool> = const { Cell::new(false) };
}

/// Makes the calling thread draw small blocks from whichever [`BlockPool`] is the global
/// allocator (`true`), or stop (`false`). Without such a global allocator it changes nothing.
/// Turn it on once set-up is done, so long-lived set-up allocations stay out of the pool.
pub fn serve_this_thread(serve: bool) {
    let _ = SERVED_HERE.try_with(|s| s.set(serve));
}

fn serves_this_thread() -> bool {
    SERVED_HERE.try_with(Cell::get).unwrap_or(false)
}

fn fits(layout: &Layout) -> bool {
    layout.size() <= BLOCK_BYTES && layout.align() <= BLOCK_BYTES
}

/// `GROUPS * 64` blocks of [`BLOCK_BYTES`] in front of the allocator `A`. Build it in a
/// `static` (its blocks must not move while handed out).
pub struct BlockPool<A, const GROUPS: usize = 4> {
    inner: A,
    /// Bit `i` of word `g` set = block `g * 64 + i` is handed out.
    used: [AtomicU64; GROUPS],
    blocks: UnsafeCell<[[Block; PER_GROUP]; GROUPS]>,
    served: AtomicU64,
    overflowed: AtomicU64,
}

// SAFETY: the blocks are only ever reached through pointers handed out while their bit is
// set, so no two owners share one; everything else is atomics and the inner allocator, which
// must itself be Sync.
unsafe impl<A: Sync, const GROUPS: usize> Sync for BlockPool<A, GROUPS> {}

/// How the pool has been used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolStats {
    /// Blocks in the pool.
    pub blocks: usize,
    /// Blocks handed out now.
    pub in_use: usize,
    /// Allocations the pool served so far.
    pub served: u64,
    /// Allocations from serving threads that fitted a block but found the pool full.
    pub overflowed: u64,
}

impl std::fmt::Display for PoolStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} of {} blocks in use, {} served, {} overflowed to the system allocator",
            self.in_use, self.blocks, self.served, self.overflowed
        )
    }
}

impl<A, const GROUPS: usize> BlockPool<A, GROUPS> {
    /// An empty pool in front of `inner`.
    pub const fn new(inner: A) -> Self {
        Self {
            inner,
            used: [const { AtomicU64::new(0) }; GROUPS],
            blocks: UnsafeCell::new([[Block([0; BLOCK_BYTES]); PER_GROUP]; GROUPS]),
            served: AtomicU64::new(0),
            overflowed: AtomicU64::new(0),
        }
    }

    /// Writes every free block once, so the pool's pages are resident before the loop runs
    /// (the blocks in use stay untouched: all free ones are taken meanwhile).
    pub fn prefault(&self) {
        for (g, word) in self.used.iter().enumerate() {
            let took = !word.fetch_or(u64::MAX, Ordering::Acquire);
            for i in (0..PER_GROUP).filter(|i| took & (1 << i) != 0) {
                // SAFETY: we own block g*64+i until the fetch_and below.
                unsafe {
                    self.block_ptr(g * PER_GROUP + i)
                        .write_bytes(0, BLOCK_BYTES)
                };
            }
            word.fetch_and(!took, Ordering::Release);
        }
    }

    /// Usage so far.
    pub fn stats(&self) -> PoolStats {
        PoolStats {
            blocks: GROUPS * PER_GROUP,
            in_use: self
                .used
                .iter()
                .map(|w| w.load(Ordering::Relaxed).count_ones() as usize)
                .sum(),
            served: self.served.load(Ordering::Relaxed),
            overflowed: self.overflowed.load(Ordering::Relaxed),
        }
    }

    fn block_ptr(&self, index: usize) -> *mut u8 {
        // SAFETY: callers pass index < GROUPS * PER_GROUP, within the blocks array.
        unsafe { self.blocks.get().cast::<Block>().add(index).cast() }
    }

    /// The block `ptr` points to, when it lies in the pool.
    fn index_of(&self, ptr: *mut u8) -> Option<usize> {
        let offset = (ptr as usize).wrapping_sub(self.blocks.get() as usize);
        (offset < GROUPS * PER_GROUP * BLOCK_BYTES).then_some(offset / BLOCK_BYTES)
    }

    /// Takes a free block: lock-free, a failed `fetch_or` means another thread won that bit.
    fn take(&self) -> Option<usize> {
        for (g, word) in self.used.iter().enumerate() {
            let mut seen = word.load(Ordering::Relaxed);
            while seen != u64::MAX {
                let bit = 1u64 << seen.trailing_ones();
                // Acquire: the previous owner's writes (released by its free) happen before ours.
                let before = word.fetch_or(bit, Ordering::Acquire);
                if before & bit == 0 {
                    return Some(g * PER_GROUP + seen.trailing_ones() as usize);
                }
                seen = before | bit;
            }
        }
        None
    }

    fn give_back(&self, index: usize) {
        let bit = 1u64 << (index % PER_GROUP);
        let before = self.used[index / PER_GROUP].fetch_and(!bit, Ordering::Release);
        debug_assert!(before & bit != 0, "block {index} freed twice");
    }

    /// A pool block for `layout`, when this thread is served and one is free.
    fn try_pool(&self, layout: &Layout) -> Option<*mut u8> {
        if !(fits(layout) && serves_this_thread()) {
            return None;
        }
        match self.take() {
            Some(i) => {
                self.served.fetch_add(1, Ordering::Relaxed);
                Some(self.block_ptr(i))
            }
            None => {
                self.overflowed.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }
}

// SAFETY: pool blocks are BLOCK_BYTES long and aligned to BLOCK_BYTES, and are handed out only
// for layouts that fit both; a block is owned from `take` to `give_back`; pointers outside the
// pool are passed to `inner` exactly as `inner` handed them out.
unsafe impl<A: GlobalAlloc, const GROUPS: usize> GlobalAlloc for BlockPool<A, GROUPS> {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        match self.try_pool(&layout) {
            Some(p) => p,
            // SAFETY: forwarded with the caller's guarantees.
            None => unsafe { self.inner.alloc(layout) },
        }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        match self.try_pool(&layout) {
            Some(p) => {
                // SAFETY: p is a block we own of at least layout.size() bytes.
                unsafe { p.write_bytes(0, layout.size()) };
                p
            }
            // SAFETY: forwarded with the caller's guarantees.
            None => unsafe { self.inner.alloc_zeroed(layout) },
        }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        match self.index_of(ptr) {
            Some(i) => self.give_back(i),
            // SAFETY: not ours, so `inner` allocated it with this layout.
            None => unsafe { self.inner.dealloc(ptr, layout) },
        }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        match self.index_of(ptr) {
            // Still fits its block.
            Some(_) if new_size <= BLOCK_BYTES => ptr,
            Some(_) => {
                // SAFETY: the caller guarantees a valid layout for new_size at this alignment.
                let new_layout =
                    unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
                // SAFETY: new_size > BLOCK_BYTES, so this goes to `inner`; on success the old
                // block's bytes are copied and the block returned.
                unsafe {
                    let new = self.inner.alloc(new_layout);
                    if !new.is_null() {
                        new.copy_from_nonoverlapping(ptr, layout.size());
                        self.dealloc(ptr, layout);
                    }
                    new
                }
            }
            // SAFETY: not ours, so `inner` allocated it with this layout.
            None => unsafe { self.inner.realloc(ptr, layout, new_size) },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::alloc::System;
    use std::sync::atomic::AtomicUsize;

    /// The system allocator, counting what reaches it.
    #[derive(Default)]
    struct Counted {
        allocs: AtomicUsize,
        frees: AtomicUsize,
    }

    unsafe impl GlobalAlloc for Counted {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            self.allocs.fetch_add(1, Ordering::Relaxed);
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            self.frees.fetch_add(1, Ordering::Relaxed);
            unsafe { System.dealloc(ptr, layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            self.allocs.fetch_add(1, Ordering::Relaxed);
            unsafe { System.realloc(ptr, layout, new_size) }
        }
    }

    type Pool = BlockPool<Counted, 1>;

    fn pool() -> Box<Pool> {
        Box::new(BlockPool::new(Counted::default()))
    }

    fn system_calls(p: &Pool) -> (usize, usize) {
        (
            p.inner.allocs.load(Ordering::Relaxed),
            p.inner.frees.load(Ordering::Relaxed),
        )
    }

    const SMALL: Layout = match Layout::from_size_align(48, 8) {
        Ok(l) => l,
        Err(_) => panic!(),
    };

    /// Serving on for the current thread while `f` runs.
    fn served<T>(f: impl FnOnce() -> T) -> T {
        serve_this_thread(true);
        let out = f();
        serve_this_thread(false);
        out
    }

    #[test]
    fn serves_small_blocks_without_the_system_allocator_and_reuses_them() {
        let p = pool();
        let (a, b) = served(|| unsafe { (p.alloc(SMALL), p.alloc(SMALL)) });
        assert!(p.index_of(a).is_some() && p.index_of(b).is_some());
        assert_ne!(a, b);
        assert_eq!(a as usize % BLOCK_BYTES, 0);
        unsafe { a.write_bytes(0xAB, 48) };
        assert_eq!(p.stats().in_use, 2);
        unsafe { p.dealloc(a, SMALL) };
        let again = served(|| unsafe { p.alloc_zeroed(SMALL) });
        assert_eq!(again, a, "the freed block is the lowest free one");
        assert!((0..48).all(|i| unsafe { *again.add(i) } == 0));
        unsafe {
            p.dealloc(again, SMALL);
            p.dealloc(b, SMALL);
        }
        let s = p.stats();
        assert_eq!((s.in_use, s.served, s.overflowed), (0, 3, 0));
        assert_eq!(system_calls(&p), (0, 0));
    }

    #[test]
    fn unserved_threads_large_and_overaligned_layouts_go_to_the_system() {
        let p = pool();
        let not_served = unsafe { p.alloc(SMALL) };
        let (large, aligned) = served(|| unsafe {
            (
                p.alloc(Layout::from_size_align(65, 8).unwrap()),
                p.alloc(Layout::from_size_align(32, 128).unwrap()),
            )
        });
        for ptr in [not_served, large, aligned] {
            assert!(p.index_of(ptr).is_none());
        }
        assert_eq!(aligned as usize % 128, 0);
        unsafe {
            p.dealloc(not_served, SMALL);
            p.dealloc(large, Layout::from_size_align(65, 8).unwrap());
            p.dealloc(aligned, Layout::from_size_align(32, 128).unwrap());
        }
        assert_eq!(system_calls(&p), (3, 3));
        assert_eq!(p.stats().served, 0);
    }

    #[test]
    fn a_full_pool_overflows_to_the_system_and_recovers() {
        let p = pool();
        let blocks: Vec<*mut u8> =
            served(|| (0..PER_GROUP).map(|_| unsafe { p.alloc(SMALL) }).collect());
        assert!(blocks.iter().all(|b| p.index_of(*b).is_some()));
        let extra = served(|| unsafe { p.alloc(SMALL) });
        assert!(p.index_of(extra).is_none());
        assert_eq!(p.stats().overflowed, 1);
        unsafe { p.dealloc(extra, SMALL) };
        unsafe { p.dealloc(blocks[7], SMALL) };
        let back = served(|| unsafe { p.alloc(SMALL) });
        assert_eq!(back, blocks[7]);
        assert_eq!(system_calls(&p), (1, 1));
    }

    #[test]
    fn realloc_keeps_contents_within_and_out_of_the_pool() {
        let p = pool();
        let a = served(|| unsafe { p.alloc(SMALL) });
        for i in 0..48 {
            unsafe { *a.add(i) = i as u8 };
        }
        let same = unsafe { p.realloc(a, SMALL, 60) };
        assert_eq!(same, a);
        let grown = unsafe { p.realloc(same, Layout::from_size_align(60, 8).unwrap(), 200) };
        assert!(p.index_of(grown).is_none());
        assert!((0..48).all(|i| unsafe { *grown.add(i) } == i as u8));
        assert_eq!(p.stats().in_use, 0, "the block came back");
        unsafe { p.dealloc(grown, Layout::from_size_align(200, 8).unwrap()) };
        assert_eq!(system_calls(&p), (1, 1));
    }

    #[test]
    fn blocks_freed_on_other_threads_come_back_and_are_never_shared() {
        let p: &'static Pool = Box::leak(pool());
        let (tx, rx) = std::sync::mpsc::sync_channel::<usize>(8);
        let freer = std::thread::spawn(move || {
            for addr in rx {
                let ptr = addr as *mut u8;
                // The byte the owner wrote is still there: nobody else had the block.
                assert_eq!(unsafe { *ptr }, (addr / BLOCK_BYTES) as u8);
                unsafe { p.dealloc(ptr, SMALL) };
            }
        });
        serve_this_thread(true);
        let mut from_pool = 0;
        for _ in 0..20_000 {
            let ptr = unsafe { p.alloc(SMALL) };
            from_pool += usize::from(p.index_of(ptr).is_some());
            unsafe { *ptr = (ptr as usize / BLOCK_BYTES) as u8 };
            tx.send(ptr as usize).unwrap();
        }
        serve_this_thread(false);
        drop(tx);
        freer.join().unwrap();
        let s = p.stats();
        assert_eq!(s.in_use, 0);
        assert_eq!(s.served as usize, from_pool);
        // The channel holds at most 8 in flight (plus one each side), far below 64 blocks.
        assert_eq!((from_pool, s.overflowed), (20_000, 0));
    }

    #[test]
    fn concurrent_serving_threads_never_get_the_same_block() {
        let p: &'static Pool = Box::leak(pool());
        let workers: Vec<_> = (0..4u8)
            .map(|id| {
                std::thread::spawn(move || {
                    serve_this_thread(true);
                    for _ in 0..5_000 {
                        let a = unsafe { p.alloc(SMALL) };
                        unsafe { a.write_bytes(id, 48) };
                        std::hint::spin_loop();
                        assert!((0..48).all(|i| unsafe { *a.add(i) } == id));
                        unsafe { p.dealloc(a, SMALL) };
                    }
                })
            })
            .collect();
        for w in workers {
            w.join().unwrap();
        }
        assert_eq!(p.stats().in_use, 0);
        assert_eq!(p.stats().served, 20_000);
    }
}
