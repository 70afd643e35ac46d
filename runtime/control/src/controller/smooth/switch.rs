//! Algorithm 2's switching, one sample at a time: the plan solved ahead is taken over at
//! its due sample, and the next request goes out then, due m samples on. The one place of
//! it: [`crate::controller::Controller::step`] runs it with the solve on the same thread, the real-time
//! scheduler ([`crate::scheduler`]) with the solve on a worker thread.

use crate::controller::ahead::AheadJob;

/// The pipeline of jobs between a controller and its solver: the spare job, the due
/// sample of the one at the solver, the answer back (early) and the first sample at which
/// the next may go. `J` is the job ([`super::Job`] for the smooth controller), `A` what the
/// solver hands back (the job, or the scheduler's job with its timing).
#[derive(Debug)]
pub(crate) struct Switch<J, A> {
    spare: Option<J>,
    answered: Option<A>,
    in_flight: Option<usize>,
    next_request: usize,
}

impl<J: AheadJob, A> Switch<J, A> {
    /// A pipeline with one job of horizon `n` (none for `n` = 0: a loop without jobs).
    pub fn new(n: usize) -> Self {
        Switch {
            spare: (n > 0).then(|| J::new(n)),
            answered: None,
            in_flight: None,
            next_request: 0,
        }
    }

    /// The answer back for a due sample ≤ `k` (`due_of` reads its due sample), if any.
    pub fn due(&mut self, k: usize, due_of: impl Fn(&A) -> usize) -> Option<A> {
        self.answered.take_if(|a| due_of(a) <= k)
    }

    /// The job to prepare and send at sample `k`, due at the returned sample k + m: when
    /// none is at the solver or back waiting, and `k` is at or past the last request's
    /// due sample.
    pub fn request(&mut self, k: usize, m: usize) -> Option<(J, usize)> {
        if self.in_flight.is_some() || self.answered.is_some() || k < self.next_request {
            return None;
        }
        let job = self.spare.take()?;
        let due = k + m;
        self.in_flight = Some(due);
        self.next_request = due;
        Some((job, due))
    }

    /// The solver's answer to the job in flight.
    pub fn answer(&mut self, a: A) {
        self.in_flight = None;
        self.answered = Some(a);
    }

    /// A job whose answer has been taken over, for the next request.
    pub fn recycle(&mut self, job: J) {
        self.spare = Some(job);
    }

    /// The due sample of the job at the solver (moved on by the scheduler at each miss).
    pub fn in_flight(&mut self) -> Option<&mut usize> {
        self.in_flight.as_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::smooth::Job;

    type J = Job<2, 1, 1>;

    /// The in-thread sequence: a request at 0 due at m, nothing more until its answer is
    /// taken over at m, then the next request at once.
    #[test]
    fn one_request_per_plan_and_the_answer_taken_at_its_due_sample() {
        let m = 3;
        let mut s = Switch::<J, J>::new(5);
        let (mut job, due) = s.request(0, m).expect("the first request");
        assert_eq!(due, 3);
        job.due = due;
        s.answer(job);
        for k in 1..3 {
            assert!(
                s.request(k, m).is_none(),
                "an answer waits: no request at {k}"
            );
            assert!(s.due(k, AheadJob::due).is_none(), "not due at {k}");
        }
        let job = s.due(3, AheadJob::due).expect("due at 3");
        assert!(
            s.request(3, m).is_none(),
            "no spare job until it is recycled"
        );
        s.recycle(job);
        assert_eq!(s.request(3, m).map(|(_, due)| due), Some(6));
    }

    /// The real-time sequence: a job not back by its deadline moves the deadline on by m
    /// (the scheduler's misses); the late answer is taken at once and the next request
    /// goes out at the same sample.
    #[test]
    fn a_late_answer_is_taken_when_it_comes_and_the_next_request_follows() {
        let m = 2;
        let mut s = Switch::<J, J>::new(4);
        let (mut job, due) = s.request(0, m).expect("request");
        job.due = due;
        if let Some(deadline) = s.in_flight() {
            *deadline += m;
        }
        assert_eq!(s.in_flight().copied(), Some(4), "moved on by m at the miss");
        assert!(s.request(3, m).is_none(), "one job at the solver at a time");
        s.answer(job);
        assert!(s.in_flight().is_none());
        let job = s.due(3, AheadJob::due).expect("late: due 2 ≤ 3");
        s.recycle(job);
        assert_eq!(s.request(3, m).map(|(_, due)| due), Some(5));
        assert!(
            Switch::<J, J>::new(0).request(0, m).is_none(),
            "no job: no request"
        );
    }
}
