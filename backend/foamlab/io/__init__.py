"""Files: the run folder writer/reader (:mod:`.rundir`), the self-contained HTML report
(:mod:`.report`) and where the dashboard's static assets live (:mod:`.assets`)."""
