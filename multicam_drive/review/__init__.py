"""``multicam-drive review``: a local web page to look at a data set's labels and correct them
by hand (labels.py: the data and its rules; server.py: HTTP; review.html: the page)."""
