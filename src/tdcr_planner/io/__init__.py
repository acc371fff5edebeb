"""File formats and what is read from or written to them.

Run logs (:mod:`.runlog`), the feedback record a robot reports (:mod:`.feedback`), plan and
result JSON (:mod:`.files`), a campaign's database rows and report records
(:mod:`.campaign_records`), TOML reading with errors that name the key (:mod:`.toml`), the
allowed ranges of every number in a file or on the command line (:mod:`.ranges`) and the wording
of written reports (:mod:`.wording`).
"""
