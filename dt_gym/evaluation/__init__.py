"""Evaluation: success statistics, closed-loop evaluation of policy variants, videos and plots."""
