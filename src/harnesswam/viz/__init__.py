"""Episode traces, HTML reports, videos."""
