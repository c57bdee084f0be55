# Collect in this process (or in one worker process with train.async_collection=true).
backend: local
