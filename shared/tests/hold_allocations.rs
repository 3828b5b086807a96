//! The real cell checks every cause of a hold every 2 ms control period.
//! A check that built its reasons as text allocated several strings a
//! period on the control thread; the reasons are values now
//! (`HoldReason`), made text only when a change is reported. This counts
//! the allocations of a held cell's periods, on this thread only.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use tandem_shared::flow::itvt::ItvtConfig;
use tandem_shared::robot::core::CONTROL_PERIOD_S;
use tandem_shared::robot::real_cell::{CommandInterface, RealCell};
use tandem_shared::robot::workcell::Workcell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: every call is passed on to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static COUNTING: Counting = Counting;

#[test]
fn a_held_cells_periods_allocate_nothing() {
    let workcell = Workcell::default();
    let config = ItvtConfig::new(workcell.in_base_frame().region);
    let mut cell = RealCell::new(&workcell, Some(config), CommandInterface::Position).unwrap();
    cell.check_controller();
    // The first step reports every cause that holds (text, once).
    cell.step(0.0);
    assert!(cell.take_safety_events().len() >= 8);
    // A second of periods with every stream unheard and the driver's state
    // unknown: eight causes hold the whole time, and none changes.
    let periods = 500;
    let before = ALLOCATIONS.with(Cell::get);
    for k in 1..=periods {
        cell.step(f64::from(k) * CONTROL_PERIOD_S);
    }
    let allocations = ALLOCATIONS.with(Cell::get) - before;
    assert!(cell.held() && cell.take_safety_events().is_empty());
    assert_eq!(allocations, 0, "{allocations} allocations in {periods} periods");
}
