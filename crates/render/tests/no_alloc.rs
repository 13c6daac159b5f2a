//! Rendering a frame of a size drawn before allocates nothing (the env renders every step).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use glam::Vec3A;
use render::{RenderParams, Renderer, SyntheticCloth};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steady_state_rendering_does_not_allocate() {
    let flat = SyntheticCloth::flat(96, 58);
    let folded = SyntheticCloth {
        fold: 0.7,
        ..flat.clone()
    };
    let (a, b) = (flat.positions(), folded.positions());
    let pickers = [Vec3A::new(-0.3, 0.1, -0.1), Vec3A::new(-0.3, 0.1, 0.1)];
    let sa = flat.scene(&a, &pickers);
    let sb = folded.scene(&b, &pickers);
    let mut renderer = Renderer::new(&RenderParams::default()).unwrap();
    // Warm up both sizes an env would alternate between (observation and video frame).
    renderer.render(&sa);
    renderer.render_size(&sa, 256, 256).unwrap();
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let mut checksum = 0u64;
    for k in 0..6 {
        let scene = if k % 2 == 0 { &sa } else { &sb };
        checksum += renderer
            .render(scene)
            .iter()
            .map(|&v| v as u64)
            .sum::<u64>();
        checksum += renderer.render_size(scene, 256, 256).unwrap()[0] as u64;
    }
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert!(checksum > 0);
    assert_eq!(after - before, 0, "allocations while rendering warm sizes");
}
