//! The runtime's example runs as a test, so that it keeps working: a run with no robot in it
//! (lockstep/examples/gust_tally.rs) ends with the tally the gusts add up to.

#[allow(dead_code)]
#[path = "../examples/gust_tally.rs"]
mod gust_tally;

#[test]
fn the_gust_and_tally_example_adds_up_every_gust_in_step_order() {
    let seed = 11;
    let total = gust_tally::run(seed).expect("the example's run");
    assert_eq!(
        total.to_bits(),
        gust_tally::expected_total(seed).to_bits(),
        "the tally's total is the sum of the {} gusts in step order",
        gust_tally::STEPS
    );
}
