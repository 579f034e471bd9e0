//! `Env::step` must not allocate in the free lumen: counts heap allocations made by the
//! stepping thread. While the tip touches the wall, rapier's collision detection (its world
//! bookkeeping) allocates a few small buffers per call; that is measured and bounded here.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use hippo_sim::endoscope::{Action, BEND_LEFT};
use hippo_sim::env::{Env, EnvConfig};
use hippo_sim::expert::Expert;

struct Counting;

thread_local! {
    static ON: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // `try_with`: the allocator may run during thread teardown.
    let _ = ON.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<T>(f: impl FnOnce() -> T) -> (T, u64) {
    COUNT.with(|c| c.set(0));
    ON.with(|on| on.set(true));
    let out = f();
    ON.with(|on| on.set(false));
    (out, COUNT.with(|c| c.get()))
}

#[test]
fn stepping_does_not_allocate() {
    let mut env = Env::new(EnvConfig::default()).unwrap();
    let expert = Expert::default();
    // Scripts that visit the free lumen, wall contacts, bends and the safety override.
    let script = |i: usize, env: &Env| match i % 200 {
        0..=119 => expert.act(&env.privileged()),
        120..=139 => Action::translate([1.0, 0.0, 0.0]),
        140..=159 => Action::bend(BEND_LEFT),
        _ => Action::translate([-1.0, 0.0, 0.3]),
    };
    // Warm-up: the first contacts size rapier's internal buffers once.
    env.reset(1);
    for i in 0..400 {
        let a = script(i, &env);
        env.step(&a, false).unwrap();
    }
    env.reset(2);
    let (mut free_allocs, mut contact_allocs) = (0, 0);
    let (mut free_steps, mut contact_steps) = (0, 0);
    for i in 0..600 {
        let a = script(i, &env);
        let (info, n) = counted(|| env.step(&a, false).map(|s| s.info));
        let info = info.unwrap();
        // Rapier runs when the mesh is within the tip radius (+0.1 mm): clearance < 0.1 mm.
        if info.clearance_m < 2e-4 {
            contact_steps += 1;
            contact_allocs += n;
        } else {
            free_steps += 1;
            free_allocs += n;
        }
    }
    assert!(
        free_steps > 300 && contact_steps > 20,
        "{free_steps} {contact_steps}"
    );
    assert_eq!(
        free_allocs, 0,
        "allocations in {free_steps} free-lumen steps"
    );
    eprintln!("rapier: {contact_allocs} allocations in {contact_steps} contact steps");
    assert!(contact_allocs <= 64 * contact_steps);
}
