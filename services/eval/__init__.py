"""The paper's experiments: judges (success and completion time from the sim's streams), the runner (one headless
lockstep graph per scenario, mode and seed) and the table (mean and sd over seeds)."""
