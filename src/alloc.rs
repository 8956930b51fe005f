//! The device binary's global allocator: size-class free lists in front of the system
//! allocator, with counters.
//!
//! The frame loop's own code allocates nothing per frame (its buffers are made at start).
//! tract, though, creates its intermediate tensors on every run, and the JPEG decoder its
//! planes on every frame. Rather than fork either, every freed block goes to a free list of
//! its power-of-two class and the next request of that class takes it back: after the first
//! frames the steady state makes no system allocation at all, memory stays at its
//! high-water mark (bounded), and an allocation costs a short spin-locked list pop. The
//! counters let a test assert exactly that (`tests/alloc.rs`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::ptr::null_mut;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, Ordering};

/// Smallest class: 16 bytes; class `k` holds blocks of `16 << k` bytes.
const MIN_SHIFT: u32 = 4;
/// Classes up to 64 MiB; larger requests go straight to the system.
const CLASSES: usize = 23;
/// Every pooled block is aligned to this; stricter requests bypass the pool.
const POOL_ALIGN: usize = 64;

struct Node {
    next: *mut Node,
}

struct Class {
    head: AtomicPtr<Node>,
    locked: AtomicBool,
}

impl Class {
    const fn new() -> Self {
        Class { head: AtomicPtr::new(null_mut()), locked: AtomicBool::new(false) }
    }

    fn with_lock<R>(&self, f: impl FnOnce(&AtomicPtr<Node>) -> R) -> R {
        while self.locked.compare_exchange_weak(false, true, Ordering::Acquire, Ordering::Relaxed).is_err() {
            std::hint::spin_loop();
        }
        let r = f(&self.head);
        self.locked.store(false, Ordering::Release);
        r
    }
}

/// Counters of a `PoolAllocator`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AllocStats {
    /// Calls to `alloc` (and `realloc` that moved), pooled or not.
    pub calls: u64,
    /// Requests the system allocator served: pool misses plus the unpooled ones.
    pub system: u64,
    /// Bytes obtained from the system and never returned (the pool's high-water mark).
    pub pooled_bytes: u64,
}

pub struct PoolAllocator {
    classes: [Class; CLASSES],
    calls: AtomicU64,
    system: AtomicU64,
    pooled_bytes: AtomicU64,
    /// Blocks taken from the system per class (where the pool's memory went).
    class_blocks: [AtomicU64; CLASSES],
    /// Freed blocks go back to the system until `begin_steady_state` (see `deferred`).
    deferred: bool,
}

/// Set once the program's start-up (model loading and optimisation) is over.
static STEADY_STATE: AtomicBool = AtomicBool::new(false);

/// Ends start-up for every `deferred` pool: from now on freed blocks are kept for reuse.
/// What start-up freed (the ONNX bytes, the parsed and the intermediate graphs) has gone
/// back to the system by then, and glibc is asked to return its free heap top, so resident
/// memory holds only what the frame loop uses.
pub fn begin_steady_state() {
    if !STEADY_STATE.swap(true, Ordering::SeqCst) {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        {
            unsafe extern "C" {
                fn malloc_trim(pad: usize) -> i32;
            }
            // SAFETY: glibc's malloc_trim only releases free memory.
            unsafe { malloc_trim(0) };
        }
    }
}

/// Fixes glibc's mmap and trim thresholds at 128 KiB, for the start of a process that loads
/// models. Left alone, glibc raises its mmap threshold each time a large mmapped block is
/// freed (up to 32 MiB), so that the model loader's later buffers (file bytes, parsed
/// tensors, the graphs before and after optimisation) come from the heap, and what they free
/// stays resident behind live blocks. Fixed, every block of 128 KiB or more is its own
/// mapping and goes back to the system when freed: the start-up peak of plain `egograsp` fell
/// by 3-6 MB (docs/speed.md). The frame loop makes no system allocation, so it does not pay
/// for the extra mappings.
pub fn fix_system_thresholds() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        unsafe extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        // glibc's malloc.h: M_TRIM_THRESHOLD -1, M_MMAP_THRESHOLD -3.
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_MMAP_THRESHOLD: i32 = -3;
        // SAFETY: mallopt only sets allocator parameters; called before any thread starts.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 128 << 10);
            mallopt(M_TRIM_THRESHOLD, 128 << 10);
        }
    }
}

impl Default for PoolAllocator {
    fn default() -> Self {
        Self::new()
    }
}

impl PoolAllocator {
    pub const fn new() -> Self {
        PoolAllocator {
            classes: [const { Class::new() }; CLASSES],
            calls: AtomicU64::new(0),
            system: AtomicU64::new(0),
            pooled_bytes: AtomicU64::new(0),
            class_blocks: [const { AtomicU64::new(0) }; CLASSES],
            deferred: false,
        }
    }

    /// A pool that keeps freed blocks only after `begin_steady_state` (the device binary's):
    /// start-up's one-off peaks are not held for the life of the process.
    pub const fn deferred() -> Self {
        let mut pool = Self::new();
        pool.deferred = true;
        pool
    }

    fn pooling(&self) -> bool {
        !self.deferred || STEADY_STATE.load(Ordering::Relaxed)
    }

    /// (block size in bytes, blocks taken from the system) of every class that has any.
    pub fn classes(&self) -> impl Iterator<Item = (usize, u64)> + '_ {
        self.class_blocks
            .iter()
            .enumerate()
            .map(|(k, n)| (Self::class_layout(k).size(), n.load(Ordering::Relaxed)))
            .filter(|&(_, n)| n > 0)
    }

    pub fn stats(&self) -> AllocStats {
        AllocStats {
            calls: self.calls.load(Ordering::Relaxed),
            system: self.system.load(Ordering::Relaxed),
            pooled_bytes: self.pooled_bytes.load(Ordering::Relaxed),
        }
    }

    /// The class of a layout, or `None` when it bypasses the pool.
    fn class_of(layout: Layout) -> Option<usize> {
        if layout.align() > POOL_ALIGN {
            return None;
        }
        let size = layout.size().max(1 << MIN_SHIFT).next_power_of_two();
        let k = (size.trailing_zeros() - MIN_SHIFT) as usize;
        (k < CLASSES).then_some(k)
    }

    fn class_layout(k: usize) -> Layout {
        // 16 << k for k < 23 is at most 64 MiB and POOL_ALIGN is a power of two: valid.
        unsafe { Layout::from_size_align_unchecked(1usize << (k as u32 + MIN_SHIFT), POOL_ALIGN) }
    }
}

unsafe impl GlobalAlloc for PoolAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.calls.fetch_add(1, Ordering::Relaxed);
        let Some(k) = Self::class_of(layout) else {
            self.system.fetch_add(1, Ordering::Relaxed);
            return unsafe { System.alloc(layout) };
        };
        let reused = self.classes[k].with_lock(|head| {
            let node = head.load(Ordering::Relaxed);
            if !node.is_null() {
                // The node was written by `dealloc` of a block of this class.
                head.store(unsafe { (*node).next }, Ordering::Relaxed);
            }
            node
        });
        if !reused.is_null() {
            return reused.cast();
        }
        self.system.fetch_add(1, Ordering::Relaxed);
        let cl = Self::class_layout(k);
        let p = unsafe { System.alloc(cl) };
        if !p.is_null() {
            self.pooled_bytes.fetch_add(cl.size() as u64, Ordering::Relaxed);
            self.class_blocks[k].fetch_add(1, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        match Self::class_of(layout) {
            None => unsafe { System.dealloc(ptr, layout) },
            Some(k) if !self.pooling() => {
                let cl = Self::class_layout(k);
                // Allocated with the class's layout (see `alloc`).
                unsafe { System.dealloc(ptr, cl) };
                self.pooled_bytes.fetch_sub(cl.size() as u64, Ordering::Relaxed);
                self.class_blocks[k].fetch_sub(1, Ordering::Relaxed);
            }
            Some(k) => {
                let node = ptr.cast::<Node>();
                self.classes[k].with_lock(|head| {
                    // Blocks are at least 16 bytes and 64-aligned: room for the link.
                    unsafe { node.write(Node { next: head.load(Ordering::Relaxed) }) };
                    head.store(node, Ordering::Relaxed);
                });
            }
        }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // Growing within the block's class keeps the block.
        if let Ok(new_layout) = Layout::from_size_align(new_size, layout.align())
            && let Some(k) = Self::class_of(layout)
            && Self::class_of(new_layout) == Some(k)
        {
            return ptr;
        }
        let Ok(new_layout) = Layout::from_size_align(new_size, layout.align()) else { return null_mut() };
        let new = unsafe { self.alloc(new_layout) };
        if !new.is_null() {
            unsafe {
                std::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size));
                self.dealloc(ptr, layout);
            }
        }
        new
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_round_up_to_powers_of_two() {
        let l = |s, a| Layout::from_size_align(s, a).unwrap();
        assert_eq!(PoolAllocator::class_of(l(1, 1)), Some(0));
        assert_eq!(PoolAllocator::class_of(l(16, 8)), Some(0));
        assert_eq!(PoolAllocator::class_of(l(17, 8)), Some(1));
        assert_eq!(PoolAllocator::class_of(l(921_600, 1)), Some(16)); // 1 MiB class
        assert_eq!(PoolAllocator::class_of(l(64 << 20, 8)), Some(22));
        assert_eq!(PoolAllocator::class_of(l((64 << 20) + 1, 8)), None);
        assert_eq!(PoolAllocator::class_of(l(64, 128)), None);
    }

    #[test]
    fn freed_blocks_are_reused_without_the_system() {
        let pool = PoolAllocator::new();
        let layout = Layout::from_size_align(1000, 8).unwrap();
        unsafe {
            let a = pool.alloc(layout);
            let b = pool.alloc(layout);
            a.write_bytes(1, 1000);
            b.write_bytes(2, 1000);
            pool.dealloc(a, layout);
            pool.dealloc(b, layout);
            let before = pool.stats();
            assert_eq!(before.system, 2);
            // LIFO: the last freed block comes back first; both without a system call.
            let c = pool.alloc(Layout::from_size_align(600, 8).unwrap());
            let d = pool.alloc(layout);
            assert_eq!((c, d), (b, a));
            assert_eq!(pool.stats().system, 2);
            assert_eq!(pool.stats().calls, 4);
            assert_eq!(pool.stats().pooled_bytes, 2048);
            // Growing inside the class keeps the block; beyond it moves and keeps the bytes.
            assert_eq!(pool.realloc(d, layout, 1024), d);
            let e = pool.realloc(d, Layout::from_size_align(1024, 8).unwrap(), 3000);
            assert_ne!(e, d);
            assert!(std::slice::from_raw_parts(e.add(8), 992).iter().all(|v| *v == 1));
            pool.dealloc(e, Layout::from_size_align(3000, 8).unwrap());
            pool.dealloc(c, Layout::from_size_align(600, 8).unwrap());
        }
    }
}
