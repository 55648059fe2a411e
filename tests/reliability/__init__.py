"""Issue 13: bad input at every boundary, untrusted files, nothing lost, numerical guards."""
