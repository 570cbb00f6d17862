#![no_main]
// Structured requests validated and planned by the analytic planner: the check lives in
// `multigrasp::fuzz_targets::plan_structured`, shared with tests/fuzz_server.rs.
use std::cell::RefCell;

use multigrasp::planner::{AnalyticConfig, AnalyticPlanner};

thread_local! {
    static PLANNER: RefCell<AnalyticPlanner> = RefCell::new(AnalyticPlanner::new(AnalyticConfig::default(), 4));
}

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    PLANNER.with(|p| {
        multigrasp::fuzz_targets::plan_structured(&mut *p.borrow_mut(), data);
    })
});
