"""The engineer's gate: approve or reject a proposal, and what approving would change.

``approval`` holds the guarded transitions and the predicted effect of a proposal.
"""
