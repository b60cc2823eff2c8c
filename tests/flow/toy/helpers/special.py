TAG = "c"
