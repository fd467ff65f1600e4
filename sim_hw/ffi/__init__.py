"""The cffi extensions: their builds, their source stamps and the checked import."""
