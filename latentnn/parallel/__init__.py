"""The asynchronous actor/learner loop (``train.mode async``)."""
