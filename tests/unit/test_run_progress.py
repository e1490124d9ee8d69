"""A tracking run's progress: samples done of the total, with an ETA (issue 12)."""

import time

from backend.runs.tracking import SamplesProgress


def test_a_tracking_runs_progress_counts_samples_of_the_total_with_an_eta():
    progress = SamplesProgress(300_000)
    assert progress(0, "running on xt1") == (0.0, "running on xt1")
    fraction, message = progress(30_000, "")
    assert fraction == 0.1 and message == "30000 of 300000 samples"
    time.sleep(0.05)
    fraction, message = progress(60_000, "")
    assert fraction == 0.2 and message.startswith("60000 of 300000 samples, about ") and message.endswith(" s to go")
    assert progress(400_000, "")[0] == 1.0  # pre-positioning rows come on top of the reference's
