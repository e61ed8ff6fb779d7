"""What a study shows: its tables as views of the run store (`views`), its figures (`figures`), the
Rerun recordings (`recording`), the summary `pipeline show` prints (`summary`), the paper's table
(`paper`), the viewer and the served dataset (`viewer`, `serving`)."""
