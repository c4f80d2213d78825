side: right
